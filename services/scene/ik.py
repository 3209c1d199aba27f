"""Damped-least-squares inverse kinematics of a site over a subset of joints."""

from __future__ import annotations

import mujoco
import numpy as np

from .errors import IKError


def _rotvec(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix (world frame)."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, r.reshape(9))
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


def solve_ik(model: mujoco.MjModel, data: mujoco.MjData, site: int, qpos_adr: np.ndarray, dof_adr: np.ndarray,
             lower: np.ndarray, upper: np.ndarray, target_pos: np.ndarray, target_mat: np.ndarray | None = None,
             q0: np.ndarray | None = None, iters: int = 300, damping: float = 0.02, tol_m: float = 1e-4,
             tol_rad: float = 1e-3, rot_weight: float = 0.3) -> tuple[np.ndarray, float, float]:
    """Move the joints at `qpos_adr` (other joints stay as in `data`) so site `site` reaches
    `target_pos` (and `target_mat` if given). `data` is a scratch copy: its qpos is overwritten.

    Returns (joint values, position error m, rotation error rad); raises IKError if not within tolerance."""
    q = np.clip(np.asarray(q0 if q0 is not None else data.qpos[qpos_adr], float).copy(), lower, upper)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    pos_err, rot_err = np.inf, 0.0
    for _ in range(iters):
        data.qpos[qpos_adr] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        e = np.asarray(target_pos) - data.site_xpos[site]
        pos_err = float(np.linalg.norm(e))
        mujoco.mj_jacSite(model, data, jacp, jacr, site)
        jac = jacp[:, dof_adr]
        if target_mat is not None:
            er = _rotvec(np.asarray(target_mat) @ data.site_xmat[site].reshape(3, 3).T)
            rot_err = float(np.linalg.norm(er))
            e = np.concatenate([e, rot_weight * er])
            jac = np.vstack([jac, rot_weight * jacr[:, dof_adr]])
        if pos_err < tol_m and rot_err < tol_rad:
            return q, pos_err, rot_err
        dq = jac.T @ np.linalg.solve(jac @ jac.T + damping**2 * np.eye(len(e)), e)
        n = np.linalg.norm(dq)
        if n > 0.3:  # keep steps small where the linearisation holds
            dq *= 0.3 / n
        q = np.clip(q + dq, lower, upper)
    raise IKError(f"IK did not converge: position error {pos_err * 1000:.2f} mm, rotation error "
                  f"{np.degrees(rot_err):.2f} deg after {iters} iterations")
