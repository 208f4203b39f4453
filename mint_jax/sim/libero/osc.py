"""robosuite's operational-space pose controller and Panda gripper, as LIBERO configures them, in JAX.

What robosuite 1.4 does per physics substep of an env step (`robots/single_arm.py: control`, `controllers/osc.py`,
`utils/control_utils.py`), written from its equations on quantities MJX computes:

- on the first substep of an env step (a new policy action), the goal: the 6 deltas clipped to the input range and
  rescaled to the output range (`scale_action`: +-0.05 m, +-0.5 rad); goal position = eef position + delta; goal
  orientation = R(delta_rot) @ eef rotation, R the axis-angle rotation, **unless all three rotation deltas are
  exactly 0**: then the previous goal orientation stays (the one set at the robot's reset, for the settling
  no-ops);
- every substep, from the state after `mj_forward`: the pose error (position; orientation as
  0.5 * sum_i r_i x d_i over the columns of the current and goal rotations), the desired force and torque
  kp * error - kd * eef velocity (J q_dot), each mapped by its own task-space inertia (`uncouple_pos_ori`):
  Lambda = pinv(J M^-1 J^T) with M the arm's block of the mass matrix; torques = J^T [Lambda_pos F; Lambda_ori T]
  + the bias forces (`qfrc_bias`: gravity and Coriolis) + the null-space term N^T M (k (q0 - q) - 2 sqrt(k) q_dot)
  (k = 10, q0 the robot's initial joints, N = I - Jbar J, Jbar = M^-1 J^T Lambda_full); clipped to the actuators'
  torque limits;
- the gripper (`PandaGripper.format_action`): an action state s in [-1, 1]^2 moved by [-1, +1] * speed *
  sign(a) every substep and clipped; ctrl = the ctrl range's middle + half its width * s.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class OSCParams:
    """The controller as a task's `meta.json` records it (`eval/clients/libero_export.py`)."""

    kp: np.ndarray  # (6,)
    kd: np.ndarray  # (6,)
    input_min: np.ndarray
    input_max: np.ndarray
    output_min: np.ndarray
    output_max: np.ndarray
    initial_joint: np.ndarray  # (7,) the null-space target
    torque_low: np.ndarray  # (7,)
    torque_high: np.ndarray
    nullspace_kp: float = 10.0
    uncouple: bool = True

    @classmethod
    def from_meta(cls, c: dict) -> OSCParams:
        if c.get("type") != "OperationalSpaceController" or not c.get("use_delta", True) or c.get("interpolator"):
            raise ValueError(
                f"controller {c.get('type')!r} (use_delta {c.get('use_delta')}, interpolator {c.get('interpolator')}):"
                " the MJX backend implements robosuite's OSC_POSE with delta actions and no interpolator, as LIBERO "
                "configures it; use the reference backend"
            )
        if c.get("position_limits") is not None or c.get("orientation_limits") is not None:
            raise ValueError("controller position / orientation limits are not implemented in the MJX backend")
        a = lambda k: np.asarray(c[k], np.float64)  # noqa: E731
        low, high = np.asarray(c["torque_limits"], np.float64)
        return cls(
            a("kp"), a("kd"), a("input_min"), a("input_max"), a("output_min"), a("output_max"),
            a("initial_joint"), low, high, float(c.get("nullspace_kp", 10.0)), bool(c.get("uncouple_pos_ori", True)),
        )  # fmt: skip


def scale_action(a, p: OSCParams):
    """robosuite's `scale_action`: clip to the input range, then map it linearly onto the output range."""
    a = jnp.clip(a, p.input_min, p.input_max)
    scale = np.abs(p.output_max - p.output_min) / np.abs(p.input_max - p.input_min)
    return (a - (p.input_max + p.input_min) / 2.0) * scale + (p.output_max + p.output_min) / 2.0


def axis_angle_to_mat(v):
    """The rotation by angle |v| about v / |v| (identity for v = 0), robosuite's axisangle2quat then quat2mat."""
    angle = jnp.linalg.norm(v)
    safe = jnp.where(angle > 1e-12, angle, 1.0)
    k = v / safe
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    r = jnp.eye(3) + jnp.sin(angle) * kx + (1.0 - jnp.cos(angle)) * (kx @ kx)
    return jnp.where(angle > 1e-12, r, jnp.eye(3))


def new_goal(action6, ee_pos, ee_mat, goal_mat, p: OSCParams):
    """The goal a policy action sets: (goal position, goal rotation); the rotation is kept when all three rotation
    deltas are exactly 0."""
    d = scale_action(action6, p)
    turned = axis_angle_to_mat(d[3:]) @ ee_mat
    keep = jnp.all(d[3:] == 0.0)
    return ee_pos + d[:3], jnp.where(keep, goal_mat, turned)


def orientation_error(desired, current):
    """robosuite's `orientation_error`: 0.5 * sum over the columns of current x desired."""
    return 0.5 * jnp.sum(jnp.cross(current.T, desired.T), axis=0)


def torques(goal_pos, goal_mat, ee_pos, ee_mat, j_pos, j_ori, mass, bias, q, qd, p: OSCParams):
    """The arm's torques (7,) for one substep. `j_pos`, `j_ori`: (3, 7) site Jacobians of the arm's dofs; `mass`:
    (7, 7) the arm's block of the mass matrix; `bias`: (7,) qfrc_bias; q, qd: (7,) joint positions and
    velocities."""
    v_pos, v_ori = j_pos @ qd, j_ori @ qd
    force = p.kp[:3] * (goal_pos - ee_pos) - p.kd[:3] * v_pos
    torque = p.kp[3:] * orientation_error(goal_mat, ee_mat) - p.kd[3:] * v_ori
    m_inv = jnp.linalg.inv(mass)
    j_full = jnp.concatenate([j_pos, j_ori], axis=0)
    lam_full = jnp.linalg.pinv(j_full @ m_inv @ j_full.T)
    if p.uncouple:
        lam_pos = jnp.linalg.pinv(j_pos @ m_inv @ j_pos.T)
        lam_ori = jnp.linalg.pinv(j_ori @ m_inv @ j_ori.T)
        wrench = jnp.concatenate([lam_pos @ force, lam_ori @ torque])
    else:
        wrench = lam_full @ jnp.concatenate([force, torque])
    tau = j_full.T @ wrench + bias
    j_bar = m_inv @ j_full.T @ lam_full
    null = jnp.eye(q.shape[0]) - j_bar @ j_full
    kp = p.nullspace_kp
    pose = mass @ (kp * (p.initial_joint - q) - 2.0 * np.sqrt(kp) * qd)
    tau = tau + null.T @ pose
    return jnp.clip(tau, p.torque_low, p.torque_high)


@dataclasses.dataclass(frozen=True)
class GripperParams:
    ctrl_low: np.ndarray  # (2,)
    ctrl_high: np.ndarray
    speed: float

    @classmethod
    def from_meta(cls, g: dict) -> GripperParams:
        if g.get("type") != "PandaGripper":
            raise ValueError(f"gripper {g.get('type')!r}: the MJX backend implements LIBERO's PandaGripper only")
        r = np.asarray(g["ctrlrange"], np.float64)
        return cls(r[:, 0], r[:, 1], float(g["speed"]))


def gripper_step(state, a, p: GripperParams):
    """One substep of the gripper: (new action state (2,), its ctrl (2,)) for gripper action `a` (-1 open, +1
    close: only its sign counts)."""
    s = jnp.clip(state + jnp.array([-1.0, 1.0]) * p.speed * jnp.sign(a), -1.0, 1.0)
    return s, (p.ctrl_high + p.ctrl_low) / 2.0 + (p.ctrl_high - p.ctrl_low) / 2.0 * s
