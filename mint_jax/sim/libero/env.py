"""A LIBERO task batched in MJX (the Warp backend): N episodes stepped together by one jitted program.

    env = LiberoEnv(LiberoTask.load(DIR))
    state = jax.jit(env.reset)(init_states)            # (N, 1 + nq + nv) -> a batched `LiberoState`
    state = jax.jit(env.step)(state, actions)          # (N, 7): one env step = `substeps` physics steps

One env step is what robosuite's `env.step` does (`osc.py`): per physics substep `mjx.forward`, the controller's
torques and the gripper's ctrl from that state (the goal set on the first substep), then `mjx.step`. Like
robosuite, nothing is forwarded after the last physics step: the poses the observation holds (`observation`: the
eef site, the finger joints) and the contacts are those computed before it, 2 ms old, as LIBERO's observations and
its success check see them. robosuite's first env step after `set_init_state` acts on the controller's view of the
arm from the reset (the bundle's `first_step`): so does this one.

MJX-JAX cannot collide LIBERO's meshes with cylinders ("(CYLINDER, MESH) collisions not implemented"), so this is
Warp only (`warp-lang`, the `warp` extra); Warp runs on the CPU too, slowly: 0.7 env steps/s at 1 env, 3.2 at 4
on a 2-core AMD EPYC (Zen 5) beside other work (2026-12-25, `benchmarks/libero_mjx.py`; the reference: 34-51 per
core without cameras). The goal check is `goals.py` (on the batched data: Warp's contacts are shared by the
worlds); cameras and the policy in the loop are not here yet.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mint_jax.sim.libero import osc
from mint_jax.sim.libero.task import LiberoTask
from mint_jax.sim.mjx_import import mjx, require_warp

STALE_KEYS = ("ee_pos", "ee_mat", "j_pos", "j_ori", "mass", "q", "qd")
# Warp preallocates contacts and constraint rows: libero_spatial task 0 peaks at 228 contacts and 693 rows (elliptic
# cones) over its reference rollout in MuJoCo C; a world past these limits loses contacts (objects sink, drift), so
# a bundle whose reference rollout peaked higher (meta.json "reference") gets twice its peaks
CONTACTS_PER_ENV = 320
CONSTRAINTS_PER_ENV = 1024


@struct.dataclass
class LiberoState:
    data: mjx.Data
    goal_mat: jax.Array  # (3, 3) the controller's orientation goal (kept by zero-rotation actions)
    grip: jax.Array  # (2,) the gripper's action state
    steps: jax.Array  # () env steps taken


class LiberoEnv:
    def __init__(self, task: LiberoTask, impl: str = "warp"):
        if impl != "warp":
            raise ValueError(
                f"impl {impl!r}: a LIBERO scene runs in MJX's Warp backend only (MJX-JAX has no (CYLINDER, MESH) "
                "collisions); use impl='warp' or the reference backend (`mint eval libero`)"
            )
        require_warp("LiberoEnv")
        self.task = task
        self.model = task.model
        self.mx = mjx.put_model(task.model, impl="warp")
        c = task.meta["controller"]
        self.site = task.id("site", c["eef_site"])
        self.site_body = int(task.model.site_bodyid[self.site])
        self.qpos_idx = np.asarray(c["qpos_index"])
        self.qvel_idx = np.asarray(c["qvel_index"])
        self.arm_act = np.asarray(c["actuators"])
        self.grip_act = np.asarray(task.meta["gripper"]["actuators"])
        self.grip_qpos = np.asarray(task.meta["gripper"]["qpos_index"])
        self.mass_index = task.mass_index
        self.goal0 = np.asarray(c["goal_ori"], np.float32)
        self.grip0 = np.asarray(task.meta["gripper"]["action_state"], np.float32)
        self.substeps = task.substeps
        peaks = task.meta.get("reference", {})
        self.contacts = max(CONTACTS_PER_ENV, 2 * int(peaks.get("peak_contacts", 0)))
        self.constraints = max(CONSTRAINTS_PER_ENV, 2 * int(peaks.get("peak_constraints", 0)))
        self.osc, self.grip_params = task.osc, task.gripper
        first = c.get("first_step") or {"fresh": True}
        self.stale = None if first["fresh"] else {k: np.asarray(first[k], np.float32) for k in STALE_KEYS}

    # ------------------------------------------------------------------ one env
    def _reset1(self, init_state, num_envs: int) -> LiberoState:
        nq = self.model.nq
        # Warp's contact buffer is shared by all worlds (`naconmax`), its constraint rows are per world (`njmax`)
        d = mjx.make_data(self.model, impl="warp", naconmax=self.contacts * num_envs, njmax=self.constraints)
        d = d.replace(time=init_state[0], qpos=init_state[1 : 1 + nq], qvel=init_state[1 + nq :])
        d = mjx.forward(self.mx, d)
        return LiberoState(d, jnp.asarray(self.goal0), jnp.asarray(self.grip0), jnp.zeros((), jnp.int32))

    def _arm(self, d):
        """The controller's inputs from a forwarded state."""
        ee_pos, ee_mat = d.site_xpos[self.site], d.site_xmat[self.site].reshape(3, 3)
        jp, jr = mjx.jac(self.mx, d, ee_pos, self.site_body)
        m_sparse = d._impl.M
        mass = jnp.where(self.mass_index > 0, m_sparse[np.maximum(self.mass_index - 1, 0)], 0.0)
        return dict(
            ee_pos=ee_pos,
            ee_mat=ee_mat,
            j_pos=jp[self.qvel_idx].T,
            j_ori=jr[self.qvel_idx].T,
            mass=mass,
            bias=d.qfrc_bias[self.qvel_idx],
            q=d.qpos[self.qpos_idx],
            qd=d.qvel[self.qvel_idx],
        )

    def _view(self, d, stale):
        """The controller's view of the arm: from `d`, or (`stale` True) robosuite's cached view from the reset,
        which the first substep of an episode acts on (`first_step` in the bundle's meta); the bias is live."""
        arm = self._arm(d)
        if self.stale is None:
            return arm
        return {k: jnp.where(stale, self.stale[k], v) if k in self.stale else v for k, v in arm.items()}

    def _step1(self, s: LiberoState, action) -> LiberoState:
        first = s.steps == 0

        def substep(carry, i):
            d, grip, goal_pos, goal_mat = carry
            d = mjx.forward(self.mx, d)
            arm = self._view(d, first & (i == 0))
            # the policy action sets the goal on the first substep, from that substep's own view
            new_pos, new_mat = osc.new_goal(action[:6], arm["ee_pos"], arm["ee_mat"], goal_mat, self.osc)
            goal_pos, goal_mat = jnp.where(i == 0, new_pos, goal_pos), jnp.where(i == 0, new_mat, goal_mat)
            tau = osc.torques(goal_pos, goal_mat, **arm, p=self.osc)
            grip, gctrl = osc.gripper_step(grip, action[6], self.grip_params)
            ctrl = d.ctrl.at[self.arm_act].set(tau.astype(d.ctrl.dtype)).at[self.grip_act].set(gctrl)
            return (mjx.step(self.mx, d.replace(ctrl=ctrl)), grip, goal_pos, goal_mat), None

        carry = (s.data, s.grip, jnp.zeros(3, s.goal_mat.dtype), s.goal_mat)
        (d, grip, _, goal_mat), _ = jax.lax.scan(substep, carry, jnp.arange(self.substeps))
        # no forward after the last physics step: its position-dependent fields (site and body poses, contacts) stay
        # those of the state before it, as robosuite's observations and LIBERO's success check read them
        return LiberoState(d, goal_mat, grip, s.steps + 1)

    def _observation1(self, s: LiberoState):
        d = s.data
        return {
            "eef_pos": d.site_xpos[self.site],
            "eef_mat": d.site_xmat[self.site].reshape(3, 3),
            "gripper_qpos": d.qpos[self.grip_qpos],
        }

    # ------------------------------------------------------------------ batched
    def reset(self, init_states) -> LiberoState:
        x = jnp.asarray(init_states, jnp.float32)
        want = 1 + self.model.nq + self.model.nv
        if x.ndim != 2 or x.shape[1] != want:
            raise ValueError(f"init_states: shape {x.shape}, want (num_envs, {want}) = 1 + nq + nv flattened states")
        return jax.vmap(lambda one: self._reset1(one, x.shape[0]))(x)

    def step(self, state: LiberoState, actions) -> LiberoState:
        return jax.vmap(self._step1)(state, jnp.asarray(actions, jnp.float32))

    def observation(self, state: LiberoState) -> dict:
        return jax.vmap(self._observation1)(state)
