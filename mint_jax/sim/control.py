"""Delta-EEF control that runs inside MJX: damped least-squares IK onto the arm's position servos.

Action (7,) in the project's canonical convention (the RLDS data's): `[dx, dy, dz, droll, dpitch, dyaw,
gripper]`, the first six an end-effector displacement per control step in the world frame (metres,
radians), the gripper in [0, 1] with 1 = open. One control step = `SUBSTEPS` physics steps (20 Hz).

    e = [dxyz ; drpy] (clipped to MAX_DPOS / MAX_DROT)
    J = [jacp ; jacr] of the 'grip' site w.r.t. the 7 arm joints          (mjx.jac; MuJoCo C's mj_jac)
    dq = J^T (J J^T + lambda^2 I)^-1 e ;   ctrl[:7] = q + dq + qfrc_bias / kp ;   ctrl[7] = 255 * gripper

The last term cancels the servos' gravity sag (position actuators: torque kp (ctrl - q) - kv qdot).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from mint_jax.sim import cphysics
from mint_jax.sim.mjx_import import mjx

SUBSTEPS = 10  # 10 x 5 ms = 50 ms per action (20 Hz)
MAX_DPOS = 0.03  # metres per control step
MAX_DROT = 0.2  # radians per control step
DAMPING = 0.05
ARM = 7


class Ids:
    """Indices into the scene (`sim/scene.py`), read once from the compiled model."""

    def __init__(self, m: mujoco.MjModel):
        self.grip_site = m.site("grip").id
        self.hand_body = m.body("hand").id
        self.cube_a = m.body("cube_a").id
        self.cube_b = m.body("cube_b").id
        self.cube_a_qadr = m.jnt_qposadr[m.joint("cube_a_joint").id]
        self.cube_b_qadr = m.jnt_qposadr[m.joint("cube_b_joint").id]
        self.finger_qadr = m.jnt_qposadr[m.joint("finger_joint1").id]
        self.target_mocap = m.body_mocapid[m.body("target").id]


def grip_pose(ids: Ids, d):
    return d.site_xpos[ids.grip_site], d.site_xmat[ids.grip_site]


def arm_ctrl(m, d, ids: Ids, action):
    """Position-servo targets (nu,) for a canonical action, from the current data `d` (kinematics
    must be current: true after `mjx.forward` / `mjx.step`)."""
    action = jnp.asarray(action, jnp.float32)
    dpos = jnp.clip(action[:3], -MAX_DPOS, MAX_DPOS)
    drot = jnp.clip(action[3:6], -MAX_DROT, MAX_DROT)
    grip = jnp.clip(action[6], 0.0, 1.0)
    J = grip_jacobian(m, d, ids)
    e = jnp.concatenate([dpos, drot])
    dq = J.T @ jnp.linalg.solve(J @ J.T + DAMPING**2 * jnp.eye(6), e)
    # gravity feed-forward: a position servo settles where kp (target - q) = the bias torque, so without
    # it the arm sags by qfrc_bias / kp and a zero action drifts; with it a zero action holds the pose
    kp = m.actuator_gainprm[:ARM, 0]
    q = d.qpos[:ARM] + dq + d.qfrc_bias[:ARM] / kp
    lo, hi = m.jnt_range[:ARM, 0], m.jnt_range[:ARM, 1]
    return jnp.concatenate([jnp.clip(q, lo, hi), (255.0 * grip)[None]])


def grip_jacobian(m, d, ids: Ids):
    """(6, 7) [jacp; jacr] of the grip site's point w.r.t. the arm joints: `mjx.jac` on mjx.Data; MuJoCo C
    data (`cphysics.CData`) carries it from `mj_jac` at the same point and body."""
    if isinstance(d, cphysics.CData):
        return d.grip_jac
    jacp, jacr = mjx.jac(m, d, d.site_xpos[ids.grip_site], ids.hand_body)  # (nv, 3) each
    return jnp.concatenate([jacp[:ARM].T, jacr[:ARM].T], axis=0)


def control_step(m, d, ids: Ids, action, c_model: mujoco.MjModel | None = None):
    """Apply one canonical action for SUBSTEPS physics steps; returns the new data. MuJoCo C data
    (`cphysics.CData`) steps in `c_model` (the MjModel `m` was put from)."""
    d = d.replace(ctrl=arm_ctrl(m, d, ids, action))
    if isinstance(d, cphysics.CData):
        if c_model is None:
            raise ValueError("control_step: MuJoCo C data (impl='c') needs c_model, the MjModel to step")
        return cphysics.step(c_model, d, SUBSTEPS)
    return jax.lax.fori_loop(0, SUBSTEPS, lambda _, x: mjx.step(m, x), d)
