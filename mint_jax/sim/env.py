"""MJX tabletop environment with brax's `Env` API (works with brax's vmap / episode / auto-reset wrappers).

    env = TabletopEnv("place")                      # or a suite: TabletopEnv(["lift", "place", ...])
    state = jax.jit(env.reset)(rng)      # brax State(pipeline_state=mjx.Data, obs, reward, done, metrics, info)
    state = jax.jit(env.reset)(rng, task_id)        # a suite's task `task_id` (may be traced / vmapped)
    state = jax.jit(env.step)(state, action)        # one control step (10 physics steps)
    env = TabletopEnv(suite, impl="warp", max_envs=4096)   # MuJoCo Warp physics (the `warp` extra)
    env = TabletopEnv(suite, impl="c")              # MuJoCo C physics in the same jitted loop (`sim/cphysics.py`)

`obs` is the 16-D state vector (`sim/tasks.py`); `reward` = 1 on success; `done` = success or the
task's horizon reached; `info` carries the task id, the step, whether the episode has succeeded, and
the task's expert phase (for scripted demonstrations). All tasks of a suite share one model, so one
compiled program steps any mix of them.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco

from mint_jax.sim.mjx_import import mjx, require_warp  # isort: skip  (before brax, which imports mujoco.mjx itself)
from brax.envs.base import Env, State  # isort: skip

import numpy as np

from mint_jax.sim import control, cphysics, flags, scene, tasks

# Physics backends: 'jax' (MJX in pure JAX, any device), 'warp' (MuJoCo Warp kernels called from JAX; needs
# `warp-lang`, the `warp` extra; fast on NVIDIA GPUs, runs on CPU too) or 'c' (MuJoCo C on the host through a
# callback, `sim/cphysics.py`: the quickstart's demos 8x and its evaluation 5x faster than on MJX-JAX on a 2-core
# CPU; no use on an accelerator). `default_impl()`
# picks 'c' on a CPU and 'jax' elsewhere. Warp allocates contacts and constraint rows up front: the scene
# emits at most 32 contacts and 138 rows per env (`sim/scene.py`).
IMPLS = ("jax", "warp", "c")
CONTACTS_PER_ENV = 32
CONSTRAINTS_PER_ENV = 160


def default_impl() -> str:
    """'c' where JAX runs on the CPU (MuJoCo C is far faster there), 'jax' on an accelerator."""
    return "c" if jax.default_backend() == "cpu" else "jax"


def resolve_impl(impl: str) -> str:
    """`impl` with 'auto' resolved (`default_impl`); an unknown name is a ValueError."""
    if impl == "auto":
        return default_impl()
    if impl not in IMPLS:
        raise ValueError(f"physics impl must be one of {IMPLS} or 'auto', got {impl!r}")
    return impl


class TabletopEnv(Env):
    """`impl`: the MJX backend (IMPLS). `max_envs`: the most envs stepped in one batch; Warp sizes its
    shared contact buffer for it (`max_envs * CONTACTS_PER_ENV`), MJX-JAX ignores it. `layouts` (tasks, 3, 2) with
    `layout_jitter` > 0: each task's episodes start around that layout (`tasks.TaskTable.of`), not anywhere in its
    range (the one-shot evaluation: the scene of the demonstration, as LIBERO's init states)."""

    def __init__(
        self,
        task,
        *,
        max_contact_points: int = scene.MAX_CONTACT_POINTS,
        max_geom_pairs: int = scene.MAX_GEOM_PAIRS,
        impl: str = "jax",
        max_envs: int = 8192,
        layouts=None,
        layout_jitter: float = 0.0,
    ):
        impl = resolve_impl(impl)
        if impl == "warp":
            require_warp()
        if impl != "c":
            flags.warn_if_slow_cpu()
        self.impl = impl
        names = [task] if isinstance(task, (str, tasks.Task)) else list(task)
        self.tasks = tuple(tasks.get_task(t) for t in names)
        self.table = tasks.TaskTable.of(self.tasks, layouts, layout_jitter)
        self.mj_model = scene.build_model(max_contact_points, max_geom_pairs)
        # impl 'c': the controller still reads the model's constants (gains, joint ranges) from an mjx.Model
        self.mjx_model = mjx.put_model(self.mj_model, impl="jax" if impl == "c" else impl)
        # Warp preallocates contacts for all worlds of a batch at once (JAX: per env, from the model)
        self._data_kw = (
            {} if impl != "warp" else {"naconmax": max_envs * CONTACTS_PER_ENV, "njmax": CONSTRAINTS_PER_ENV}
        )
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

    @staticmethod
    def where(mask_N, new, old):
        """Per env, `new` where mask else `old`, over two batched states (e.g. auto-reset). Leaves without
        the env axis (Warp's contact arrays are shared by all worlds of a batch and rebuilt every step)
        are taken from `old`."""
        n = mask_N.shape[0]

        def pick(a, b):
            if a.ndim == 0 or a.shape[0] != n:
                return b
            return jnp.where(mask_N.reshape((-1,) + (1,) * (a.ndim - 1)), a, b)

        return jax.tree.map(pick, new, old)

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
        a_xy, b_xy, t_xy = tasks.sample_layout(
            tab.lo[task_id], tab.hi[task_id], rng, tab.anchor[task_id], tab.jitter[task_id]
        )
        q = self._home
        q = q.at[ids.cube_a_qadr : ids.cube_a_qadr + 3].set(jnp.concatenate([a_xy, jnp.array([scene.CUBE_HALF])]))
        q = q.at[ids.cube_b_qadr : ids.cube_b_qadr + 3].set(jnp.concatenate([b_xy, jnp.array([scene.CUBE_HALF])]))
        if self.impl == "c":
            d = cphysics.make_data(self.mj_model)
        else:
            d = mjx.make_data(self.mjx_model if self.impl == "jax" else self.mj_model, impl=self.impl, **self._data_kw)
        mocap = d.mocap_pos.at[ids.target_mocap].set(jnp.concatenate([t_xy, jnp.array([0.001])]))
        ctrl = jnp.concatenate([q[: control.ARM], jnp.array([255.0])])
        d = d.replace(qpos=q, ctrl=ctrl, mocap_pos=mocap)
        d = cphysics.forward(self.mj_model, d) if self.impl == "c" else mjx.forward(self.mjx_model, d)
        obs = self.state_vector(d)
        zero = jnp.zeros((), jnp.float32)
        info = {
            "task": task_id,
            "phase": jnp.zeros((), jnp.int32),
            "phase_t": jnp.zeros((), jnp.int32),
            "t": jnp.zeros((), jnp.int32),
            "success": jnp.zeros((), bool),
        }
        return State(d, obs, zero, zero, {"success": zero}, info)

    def step(self, state: State, action) -> State:
        d = control.control_step(self.mjx_model, state.pipeline_state, self.ids, action, c_model=self.mj_model)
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
        act, nxt, label = tasks.expert_action(
            self.table.kind[tid], state.obs, info["phase"], info["phase_t"], self.table.swap[tid]
        )
        new = dict(info)
        new["phase_t"] = jnp.where(nxt != info["phase"], 0, info["phase_t"] + 1)
        new["phase"] = nxt
        return act, new, label


def mujoco_c_rollout(env: TabletopEnv, qpos, ctrl_seq, substeps: int = control.SUBSTEPS):
    """Plain MuJoCo C stepping of the same model with fixed controls (the MJX agreement baseline)."""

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
