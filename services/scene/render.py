"""Renderer: pixels of a scene snapshot from one of its cameras (its own model, built from the
spec carried in the snapshot). Create it in the thread that renders (OpenGL contexts are per thread)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from .cameras import CAMERAS  # noqa: E402
from .errors import SnapshotMismatch  # noqa: E402
from .scene import Scene  # noqa: E402
from .spec import SceneSpec  # noqa: E402

_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)
FLAT_RGB = (255, 0, 255)
"""What a covered scene element is drawn in (emission only, so light and shading leave it exactly this)."""
CARRIER_FILL = 128
"""Hidden carrier pixels turn this gray: the reward preprocess' focus fill, so object-centred and
carrier-hiding input read a covered pixel alike (a test keeps the two equal)."""


def render_on_one_core() -> None:
    """Have Mesa's software renderer (llvmpipe) draw in the rendering thread itself, in this process
    and the ones it starts, where renderers run side by side to fill the cores (demos rendered in
    parallel, evaluation rows two at a time): its default, a thread per core for each renderer, then
    only adds switching and copies. The pixels are the same; a GPU driver ignores the variable. Call
    it before the first render (Mesa reads it when the context is made); a value already set wins."""
    os.environ.setdefault("LP_NUM_THREADS", "0")


class Renderer:
    """Deterministic offscreen rendering of a scene (HxWx3 uint8 RGB). Shadows are off by default:
    with software OpenGL they cost several times the frame time."""

    def __init__(self, spec: SceneSpec | dict, width: int = 580, height: int = 580, shadows: bool = False):
        self.scene = Scene(spec)
        self.spec = self.scene.spec
        self.width, self.height = int(width), int(height)
        self._gl = _Offscreen(self.scene.model, self.width, self.height)
        self._shadows = shadows
        self._task = frozenset(int(g) for g in self.scene.task_geoms)
        self._carrier = frozenset(int(g) for g in self.scene.carrier_geoms)

    def render(self, snapshot: dict | None = None, camera: str = "main", hide_carrier: bool = False,
               hide_scene: bool = False) -> np.ndarray:
        """Render `snapshot` (default: the scene's current state) from `camera` (main or side).

        hide_carrier: what carries the object (the robot, or a demonstrator's hand) turns
        CARRIER_FILL gray (exactly its pixels: see _Offscreen.colour_covered), so a task function learned from
        people never sees the arm that servos and the arm is not the hand it learned from.
        hide_scene: everything but the task's object and target turns CARRIER_FILL (the carrier
        too): object-centred input for any colours, where the focus colours need saturated hues
        (plug_in's white socket has none)."""
        if camera not in CAMERAS:
            raise SnapshotMismatch(f"camera {camera!r} is not one of {sorted(CAMERAS)}")
        if snapshot is not None:
            self.scene.apply(snapshot)
        self._gl.update(self.scene.data, camera, self._shadows)
        if not (hide_scene or hide_carrier):
            return self._gl.colour()
        if hide_scene:  # everything but the task's geoms, whatever kind of scene element
            return self._gl.colour_covered(lambda objtype, objid: objtype != _GEOM or objid not in self._task)
        return self._gl.colour_covered(lambda objtype, objid: objtype == _GEOM and objid in self._carrier)

    def carrier_mask(self) -> np.ndarray:
        """(H, W) bool: the carrier's pixels in the last rendered view (a segmentation pass of the same scene)."""
        return self._geom_mask(self.scene.carrier_geoms)

    def _geom_mask(self, geoms: np.ndarray) -> np.ndarray:
        """(H, W) bool: the pixels of `geoms` in the last rendered view (a segmentation pass)."""
        return self._gl.geom_mask(geoms)

    def close(self) -> None:
        self._gl.close()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Offscreen:
    """MuJoCo's offscreen pipeline, as mujoco.Renderer drives it, plus hiding in the colour pass
    itself (colour_covered) and a segmentation read that looks up only the geoms asked for, where
    mujoco.Renderer maps every pixel to an (id, type) pair."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int):
        self.model = model
        self.rect = mujoco.MjrRect(0, 0, width, height)
        self.scn = mujoco.MjvScene(model, maxgeom=10000)
        self.opt = mujoco.MjvOption()
        self.cam = mujoco.MjvCamera()
        self.cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.gl = mujoco.GLContext(width, height)
        self.gl.make_current()
        self.ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.ctx)
        self._rgb = np.empty((height, width, 3), np.uint8)
        self._fill = np.full_like(self._rgb, CARRIER_FILL)

    def update(self, data: mujoco.MjData, camera: str, shadows: bool) -> None:
        self.cam.fixedcamid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self.cam.fixedcamid < 0:
            raise SnapshotMismatch(f"camera {camera!r} is not in this scene's model")
        mujoco.mjv_updateScene(self.model, data, self.opt, None, self.cam, mujoco.mjtCatBit.mjCAT_ALL, self.scn)
        self.scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows

    def _pass(self, segment: bool) -> np.ndarray:
        """One pass into the offscreen buffer, read as (H, W, 3) uint8 top row first."""
        self.scn.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = segment
        self.scn.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = segment
        self.gl.make_current()
        mujoco.mjr_render(self.rect, self.scn, self.ctx)
        mujoco.mjr_readPixels(self._rgb, None, self.rect, self.ctx)
        return self._rgb[::-1]  # OpenGL's rows start at the bottom

    def colour(self) -> np.ndarray:
        return self._pass(False).copy()

    def colour_covered(self, covers) -> np.ndarray:
        """The colour image with every scene element with ``covers(objtype, objid)`` turned
        CARRIER_FILL gray, in one pass: those elements are drawn in flat FLAT_RGB, whose pixels are exactly what a
        segmentation pass gives them (a test checks it on every task, variation and camera), where
        segmentation is a second pass as dear as the colour one. Background (no element) keeps
        the clear colour, where segmentation would count it as not an element: no camera of our
        scenes shows any (the same test)."""
        for i in range(self.scn.ngeom):
            g = self.scn.geoms[i]
            if covers(int(g.objtype), int(g.objid)):
                g.rgba[:] = (FLAT_RGB[0] / 255, FLAT_RGB[1] / 255, FLAT_RGB[2] / 255, 1.0)
                g.emission, g.specular, g.shininess, g.reflectance = 1.0, 0.0, 0.0, 0.0
                g.matid, g.texid = -1, -1
                g.transparent = 0
        img = np.ascontiguousarray(self._pass(False))
        # OpenCV: one pass over the frame, far cheaper than numpy's per-channel comparisons
        covered = cv2.inRange(img, FLAT_RGB, FLAT_RGB)
        cv2.copyTo(self._fill, covered, img)
        return img

    def geom_mask(self, geoms: np.ndarray) -> np.ndarray:
        """(H, W) bool: the pixels of `geoms` in the scene of the last update (segmentation pass)."""
        ids = self._pass(True).astype(np.int32)
        ids = ids[..., 0] | (ids[..., 1] << 8) | (ids[..., 2] << 16)  # segid + 1, 0 for the background
        wanted = set(int(g) for g in geoms)
        lut = np.zeros(self.scn.ngeom + 2, bool)
        for i in range(self.scn.ngeom):
            g = self.scn.geoms[i]
            if g.segid >= 0 and g.objtype == _GEOM and g.objid in wanted:
                lut[g.segid + 1] = True
        return lut[np.minimum(ids, len(lut) - 1)]

    def close(self) -> None:
        if self.gl is not None:
            self.gl.make_current()
            self.ctx.free()
            self.gl.free()
            self.gl = None
