"""The learned field along straight lines out of the goal: each view's goal level - potential
(the servo's `--learned-signal potential` error, R(b -> goal) before its tanh) at the robot's exact
renders, from the goal through a seeded start out to 35 cm (arm6, stack_blocks).

    .venv/bin/python reports/services17/ray_potentials.py MAIN.safetensors LEFT.safetensors 4,0,6,8

Where the object leaves a camera's crop, the value stops changing (an empty crop scores one
level): a value there below the far frames' means leaving the view pays.
"""

from __future__ import annotations

import os
import sys

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", ".."))

from services.reward.model import open_runner  # noqa: E402
from services.scene import Renderer, SceneSpec, World  # noqa: E402


def main(main_model: str, left_model: str, seeds: str) -> None:
    run = {"main": open_runner(main_model, "cpu"), "left": open_runner(left_model, "cpu")}
    for seed in (int(s) for s in seeds.split(",")):
        spec = SceneSpec(robot="arm6", task="stack_blocks", seed=seed)
        w = World(spec)
        rend = {c: Renderer(spec, width=580, height=580) for c in run}
        w.reset(seed)
        start = w.object_pos.copy()
        w.teleport(w.goal_q)
        goal = w.object_pos.copy()
        u = (start - goal) / np.linalg.norm(start - goal)
        cells = []
        for d in np.arange(0.0, 0.36, 0.025):
            try:
                q = w.solve_ik(goal + d * u, w.task.controlled_joints, None, q0=w.goal_q, tol_m=1e-3)
            except Exception:  # noqa: BLE001 - out of reach: say so in the row
                cells.append(f"{d * 100:.0f}: IK")
                continue
            w.teleport(q)
            err = {c: float(r.level_gap_from_potential(r.potentials_prepped(r.prep(rend[c].render(w.snapshot(), c))[None])[0]).mean())
                   for c, r in run.items()}
            cells.append(f"{d * 100:.0f}: {err['main']:.2f}/{err['left']:.2f}")
        for r in rend.values():
            r.close()
        print(f"seed {seed} (start {np.linalg.norm(start - goal) * 100:.1f} cm), cm: main/left  " + "  ".join(cells))


if __name__ == "__main__":
    if len(sys.argv) != 4:
        raise SystemExit(__doc__)
    main(*sys.argv[1:])
