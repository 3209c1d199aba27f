"""What carries the object in a demonstration: a bare hand, or a hand holding a copy of the
robot's gripper. Geometry is built in the carrier frame, which is the grasp frame (object body
frame), so the object sits exactly where the robot would hold it."""

from __future__ import annotations

import mujoco
import numpy as np

from .geom import add, mat_to_quat
from .robots import load_robot_spec, robot_path
from .spec import HandLook

SKIN_TONES = [(0.96, 0.80, 0.69), (0.90, 0.70, 0.58), (0.80, 0.58, 0.44), (0.63, 0.43, 0.30), (0.45, 0.30, 0.20),
              (0.32, 0.21, 0.14)]
FOREARM_DIR = np.array([0.45, 0.55, 0.7]) / np.linalg.norm([0.45, 0.55, 0.7])  # up, away from both cameras


def sample_hand_look(rng: np.random.Generator) -> HandLook:
    """A random demonstrator: skin tone and brightness, hand size, finger length and spread, sleeve."""
    tone = np.asarray(SKIN_TONES[int(rng.integers(len(SKIN_TONES)))])
    skin = np.clip(tone * rng.uniform(0.8, 1.15) + rng.normal(0, 0.02, 3), 0, 1)
    sleeve = np.clip(rng.uniform(0.1, 0.8, 3), 0, 1)
    return HandLook(skin_rgb=tuple(float(c) for c in skin), sleeve_rgb=tuple(float(c) for c in sleeve),
                    scale=float(rng.uniform(0.85, 1.2)), finger_length=float(rng.uniform(0.8, 1.25)),
                    finger_spread_deg=float(rng.uniform(0.0, 25.0)))


def _forearm(body, start, look: HandLook, length: float) -> None:
    s = look.scale
    start = np.asarray(start, float)
    end = start + FOREARM_DIR * length * s
    add(body, "capsule", [0.028 * s], fromto=(*start, *end), rgba=look.skin_rgb, name="hand_forearm")
    sleeve0 = start + FOREARM_DIR * 0.14 * s
    add(body, "capsule", [0.036 * s], fromto=(*sleeve0, *(end + FOREARM_DIR * 0.1)), rgba=look.sleeve_rgb,
        name="hand_sleeve")


def build_hand(body, look: HandLook, top: float, half_x: float) -> None:
    """A hand pinching the object from above: palm over its +x side, four fingers over the top and
    down its -x face, the thumb on its +x face, the forearm leaving to the right."""
    s, fl = look.scale, look.finger_length
    skin = look.skin_rgb
    palm = np.array([half_x + 0.032 * s, 0.024 * s, top + 0.02 * s])  # behind centre: front face stays visible
    add(body, "box", [0.034 * s, 0.036 * s, 0.011 * s], pos=palm, rgba=skin, name="hand_palm")
    spread = np.radians(look.finger_spread_deg)
    for i in range(4):
        k = i - 1.5
        y0 = palm[1] + k * 0.017 * s
        base = np.array([palm[0] - 0.032 * s, y0, top + 0.016 * s])
        fan = k * spread / 3.0  # fingers fan out around the middle
        knuckle = np.array([-half_x - 0.006, y0 + np.sin(fan) * 0.03, top + 0.008])
        tip = knuckle + np.array([-0.004, np.sin(fan) * 0.01, -0.032 * fl * s * (1.0 - 0.12 * abs(k))])
        r = 0.0078 * s * (1.0 - 0.08 * abs(k))
        add(body, "capsule", [r], fromto=(*base, *knuckle), rgba=skin, name=f"hand_finger{i}_a")
        add(body, "capsule", [r * 0.95], fromto=(*knuckle, *tip), rgba=skin, name=f"hand_finger{i}_b")
    t0 = np.array([palm[0] - 0.004 * s, palm[1] - 0.03 * s, top + 0.012 * s])
    t1 = np.array([half_x + 0.007, 0.0, top - 0.016 * fl])
    add(body, "capsule", [0.0105 * s], fromto=(*t0, *t1), rgba=skin, name="hand_thumb")
    _forearm(body, palm + np.array([0.03 * s, 0.01 * s, 0.006 * s]), look, 0.34)


def gripper_in_grasp_frame(robot: str) -> tuple[np.ndarray, np.ndarray]:
    """Pose (pos, quat) of the robot's `gripper` body in its `grasp` site frame."""
    model = mujoco.MjModel.from_xml_path(str(robot_path(robot)))
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    rg, pg = data.body("gripper").xmat.reshape(3, 3), data.body("gripper").xpos
    rs, ps = data.site("grasp").xmat.reshape(3, 3), data.site("grasp").xpos
    r_rel = rs.T @ rg
    p_rel = rs.T @ (pg - ps)
    return p_rel, mat_to_quat(r_rel)


def build_gripper_tool(body, robot: str, look: HandLook) -> None:
    """A copy of the robot's gripper on a handle, held by a hand; the object sits at its grasp site."""
    pos, quat = gripper_in_grasp_frame(robot)
    tool = body.add_frame().attach_body(load_robot_spec(robot).body("gripper"), "tool/", "")
    tool.pos, tool.quat = pos.tolist(), quat.tolist()  # replaces the pose it had on the robot
    top = float(pos[2]) + 0.008  # the gripper's mount flange
    s = look.scale
    add(body, "cylinder", [0.014, 0.055], pos=(0, 0, top + 0.055), rgba=(0.10, 0.10, 0.11), name="tool_handle")
    skin = look.skin_rgb
    zc = top + 0.065
    add(body, "box", [0.012 * s, 0.030 * s, 0.035 * s], pos=(0.026 * s, 0.0, zc), rgba=skin, name="hand_palm")
    for i in range(4):
        z = zc - 0.03 * s + i * 0.02 * s * (1 + look.finger_spread_deg / 60)
        r = 0.0085 * s
        a = (0.022 * s, -0.014 * s, z)
        b = (-0.004, -0.020 * s * look.finger_length, z)
        c = (-0.020 * look.finger_length, -0.002, z)
        add(body, "capsule", [r], fromto=(*a, *b), rgba=skin, name=f"hand_finger{i}_a")
        add(body, "capsule", [r], fromto=(*b, *c), rgba=skin, name=f"hand_finger{i}_b")
    add(body, "capsule", [0.0105 * s], fromto=(0.024 * s, 0.02 * s, zc + 0.02 * s, -0.004, 0.018 * s, zc + 0.045 * s),
        rgba=skin, name="hand_thumb")
    _forearm(body, (0.04 * s, 0.0, zc + 0.01), look, 0.32)
