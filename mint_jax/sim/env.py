"""MJX tabletop environment with brax's `Env` API (works with brax's vmap / episode / auto-reset wrappers).

    env = TabletopEnv("place")                      # or a suite: TabletopEnv(["lift", "place", ...])
    state = jax.jit(env.reset)(rng)                 # brax State(pipeline_state=mjx.Data, obs, reward, done, metrics, info)
    state = jax.jit(env.reset)(rng, task_id)        # a suite's task `task_id` (may be traced / vmapped)
    state = jax.jit(env.step)(state, action)        # one control step (10 physics steps)

`obs` is the 16-D state vector (`sim/tasks.py`); `reward` = 1 on success; `done` = success or the
task's horizon reached; `info` carries the task id, the step, whether the episode has succeeded, and
the task's expert phase (for scripted demonstrations). All tasks of a suite share one model, so one
compiled program steps any mix of them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
from brax.envs.base import Env, State
from mujoco import mjx

from mint_jax.sim import control, flags, scene, tasks


class TabletopEnv(Env):
    def __init__(self, task, *, max_contact_points: int = scene.MAX_CONTACT_POINTS,
                 max_geom_pairs: int = scene.MAX_GEOM_PAIRS):
        flags.warn_if_slow_cpu()
        names = [task] if isinstance(task, (str, tasks.Task)) else list(task)
        self.tasks = tuple(tasks.get_task(t) for t in names)
        self.table = tasks.TaskTable.of(self.tasks)
        self.mj_model = scene.build_model(max_contact_points, max_geom_pairs)
        self.mjx_model = mjx.put_model(self.mj_model)
        self.ids = control.Ids(self.mj_model)
        self._home = jnp.asarray(scene.home_qpos(self.mj_model), jnp.float32)

    @property
    def task(self) -> tasks.Task:
        """The first (for a single-task env: the) task."""
        return self.tasks[0]

    @property
    def max_horizon(self) -> int:
        return max(t.horizon for t in self.tasks)

    # ------------------------------------------------------------------ brax API
    @property
    def observation_size(self) -> int:
        return tasks.STATE_DIM

    @property
    def action_size(self) -> int:
        return 7

    @property
    def backend(self) -> str:
        return "mjx"

    def state_vector(self, d):
        ids = self.ids
        grip = d.site_xpos[ids.grip_site]
        opening = d.qpos[ids.finger_qadr] + d.qpos[ids.finger_qadr + 1]
        a = d.xpos[ids.cube_a]
        b = d.xpos[ids.cube_b]
        t = d.mocap_pos[ids.target_mocap]
        return jnp.concatenate([grip, opening[None], a, b, t, a - grip]).astype(jnp.float32)

    def reset(self, rng, task_id=0) -> State:
        ids, tab = self.ids, self.table
        task_id = jnp.asarray(task_id, jnp.int32)
        a_xy, b_xy, t_xy = tasks.sample_layout(tab.lo[task_id], tab.hi[task_id], rng)
        q = self._home
        q = q.at[ids.cube_a_qadr:ids.cube_a_qadr + 3].set(jnp.concatenate([a_xy, jnp.array([scene.CUBE_HALF])]))
        q = q.at[ids.cube_b_qadr:ids.cube_b_qadr + 3].set(jnp.concatenate([b_xy, jnp.array([scene.CUBE_HALF])]))
        d = mjx.make_data(self.mjx_model)
        mocap = d.mocap_pos.at[ids.target_mocap].set(jnp.concatenate([t_xy, jnp.array([0.001])]))
        ctrl = jnp.concatenate([q[:control.ARM], jnp.array([255.0])])
        d = d.replace(qpos=q, ctrl=ctrl, mocap_pos=mocap)
        d = mjx.forward(self.mjx_model, d)
        obs = self.state_vector(d)
        zero = jnp.zeros((), jnp.float32)
        info = {"task": task_id, "phase": jnp.zeros((), jnp.int32), "phase_t": jnp.zeros((), jnp.int32),
                "t": jnp.zeros((), jnp.int32), "success": jnp.zeros((), bool)}
        return State(d, obs, zero, zero, {"success": zero}, info)

    def step(self, state: State, action) -> State:
        d = control.control_step(self.mjx_model, state.pipeline_state, self.ids, action)
        obs = self.state_vector(d)
        tid = state.info["task"]
        ok = tasks.success(self.table.kind[tid], obs, self.table.swap[tid])
        info = dict(state.info)
        info["t"] = state.info["t"] + 1
        info["success"] = state.info["success"] | ok
        okf = ok.astype(jnp.float32)
        done = (ok | (info["t"] >= self.table.horizon[tid])).astype(jnp.float32)
        return state.replace(pipeline_state=d, obs=obs, reward=okf, done=done, metrics={"success": okf}, info=info)

    # ------------------------------------------------------------------ expert
    def expert(self, state: State):
        """(action, new info with the advanced phase, phase label) of the scripted expert."""
        info = state.info
        tid = info["task"]
        act, nxt, label = tasks.expert_action(self.table.kind[tid], state.obs, info["phase"], info["phase_t"],
                                              self.table.swap[tid])
        new = dict(info)
        new["phase_t"] = jnp.where(nxt != info["phase"], 0, info["phase_t"] + 1)
        new["phase"] = nxt
        return act, new, label


def mujoco_c_rollout(env: TabletopEnv, qpos, ctrl_seq, substeps: int = control.SUBSTEPS):
    """Plain MuJoCo C stepping of the same model with fixed controls (the MJX agreement baseline)."""
    import numpy as np

    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(qpos)
    out = []
    for ctrl in np.asarray(ctrl_seq):
        d.ctrl[:] = ctrl
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        out.append(d.qpos.copy())
    return np.stack(out)
