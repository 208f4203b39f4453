"""MuJoCo C physics inside the jitted loops: `TabletopEnv(impl='c')`, the fast backend on a CPU.

On XLA:CPU MJX's JAX backend made the quickstart's 480 demonstrations (28,620 kept control steps of 10 physics
steps) in 340 s, where plain MuJoCo C does 26,358 physics steps/s on one core; with this backend they take 41 s
(2-core Zen 1 EPYC, 2026-12-24, docs/results.md). The `c` backend keeps every other part
of the loop (the controller, the tasks' success and expert functions, the policy, the ensemblers) in JAX
and jitted, and calls MuJoCo C for the physics through `jax.pure_callback`: one host call per control
step for a whole batch of envs (`vmap` hands the callback the batched arrays).

    d = make_data(m)                         # CData of zeros (one env)
    d = forward(m, d.replace(qpos=q, ...))   # mj_forward: kinematics for the new state
    d = step(m, d.replace(ctrl=u), n=10)     # n x mj_step with fixed controls
    (any leading batch axes, or `vmap`: one host call for the whole batch either way)

`CData` carries the state MuJoCo C needs to continue (qpos, qvel, act, ctrl, mocap, warm start, time) and
the derived quantities the env reads (site / body positions, site frames, the bias forces, and the grip
site's Jacobian for the controller, `control.grip_jacobian`). The derived fields are what MjData holds
after the call, which is what `mjx.step` leaves in mjx.Data too: the kinematics of the last physics step's
start (`mj_step` = forward, then integrate). The state round-trips as float32, like MJX's.

The callback is pure (all state goes in and comes out), single-threaded (MuJoCo's bindings keep the GIL
in `mj_step`: two Python threads ran slower than one) and deterministic.
"""

from __future__ import annotations

import functools
import threading

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct

ARM = 7  # the arm's joints (`control.ARM`; the Jacobian's columns)


@struct.dataclass
class CData:
    """One env's MuJoCo C data as JAX arrays (a pytree; batched along a leading axis under `vmap`)."""

    # state
    qpos: jax.Array  # (nq,)
    qvel: jax.Array  # (nv,)
    act: jax.Array  # (na,)
    ctrl: jax.Array  # (nu,)
    mocap_pos: jax.Array  # (nmocap, 3)
    mocap_quat: jax.Array  # (nmocap, 4)
    qacc_warmstart: jax.Array  # (nv,)
    time: jax.Array  # ()
    # derived (MjData after the call)
    xpos: jax.Array  # (nbody, 3)
    site_xpos: jax.Array  # (nsite, 3)
    site_xmat: jax.Array  # (nsite, 3, 3)
    qfrc_bias: jax.Array  # (nv,)
    grip_jac: jax.Array  # (6, ARM) [jacp; jacr] of the 'grip' site's point w.r.t. the arm joints


STATE = ("qpos", "qvel", "act", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart", "time")
DERIVED = ("xpos", "site_xpos", "site_xmat", "qfrc_bias", "grip_jac")


def _shapes(m: mujoco.MjModel) -> dict[str, tuple[int, ...]]:
    return {
        "qpos": (m.nq,),
        "qvel": (m.nv,),
        "act": (m.na,),
        "ctrl": (m.nu,),
        "mocap_pos": (m.nmocap, 3),
        "mocap_quat": (m.nmocap, 4),
        "qacc_warmstart": (m.nv,),
        "time": (),
        "xpos": (m.nbody, 3),
        "site_xpos": (m.nsite, 3),
        "site_xmat": (m.nsite, 3, 3),
        "qfrc_bias": (m.nv,),
        "grip_jac": (6, ARM),
    }


def make_data(m: mujoco.MjModel) -> CData:
    """The model's default data (MjData after `mj_resetData`), derived fields zero until `forward`."""
    d = mujoco.MjData(m)
    vals = {k: np.zeros(s, np.float32) for k, s in _shapes(m).items()}
    vals.update(
        qpos=d.qpos.astype(np.float32),
        mocap_pos=d.mocap_pos.astype(np.float32),
        mocap_quat=d.mocap_quat.astype(np.float32),
    )
    return CData(**{k: jnp.asarray(v) for k, v in vals.items()})


class _Host:
    """The host side of one model: one scratch MjData (behind a lock: XLA may call from any of its threads;
    a thread-local MjData crashed when XLA's short-lived callback thread exited), the grip site's ids."""

    def __init__(self, m: mujoco.MjModel, grip_site: str = "grip"):
        self.m = m
        self.site = m.site(grip_site).id
        self.body = int(m.site_bodyid[self.site])
        self.shapes = _shapes(m)
        # the state fields the callback passes: zero-size ones (`act` of a model without activations) stay in
        # JAX (XLA:CPU crashed on a zero-size callback result under vmap, jax 0.10.2)
        self.state = tuple(k for k in STATE if np.prod(self.shapes[k], dtype=np.int64) > 0 or k == "time")
        self._d = mujoco.MjData(m)
        self._lock = threading.Lock()

    @property
    def fields(self) -> tuple[str, ...]:
        """The callback's results, in order."""
        return (*self.state, *DERIVED)

    def run(self, nstep: int, *arrays):
        """The callback: `arrays` are `self.state`'s fields with any leading batch shape; -> `self.fields`."""
        with self._lock:
            return self._run(nstep, arrays)

    def _run(self, nstep: int, arrays):
        m, d = self.m, self._d
        lead = arrays[0].shape[:-1]
        n = int(np.prod(lead, dtype=np.int64))
        flat = [np.asarray(a, np.float64).reshape((n,) + self.shapes[k]) for k, a in zip(self.state, arrays)]
        out = {k: np.empty((n,) + self.shapes[k], np.float32) for k in self.fields}
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        for i in range(n):
            for k, a in zip(self.state, flat):
                if k == "time":
                    d.time = a[i]
                else:
                    getattr(d, k)[:] = a[i]
            if nstep == 0:
                mujoco.mj_forward(m, d)
            else:
                for _ in range(nstep):
                    mujoco.mj_step(m, d)
            for k in self.state:
                out[k][i] = d.time if k == "time" else getattr(d, k)
            out["xpos"][i] = d.xpos
            out["site_xpos"][i] = d.site_xpos
            out["site_xmat"][i] = d.site_xmat.reshape(-1, 3, 3)
            out["qfrc_bias"][i] = d.qfrc_bias
            mujoco.mj_jac(m, d, jacp, jacr, d.site_xpos[self.site], self.body)
            out["grip_jac"][i, :3] = jacp[:, :ARM]
            out["grip_jac"][i, 3:] = jacr[:, :ARM]
        return tuple(out[k].reshape(lead + self.shapes[k]) for k in self.fields)


@functools.lru_cache(maxsize=8)
def _host(m: mujoco.MjModel) -> _Host:
    return _Host(m)


def _call(m: mujoco.MjModel, d: CData, nstep: int) -> CData:
    host = _host(m)
    lead = jnp.shape(d.qpos)[:-1]  # a batch of envs without vmap; under vmap the callback sees the batch anyway
    result = tuple(jax.ShapeDtypeStruct(lead + host.shapes[k], jnp.float32) for k in host.fields)
    args = tuple(jnp.asarray(getattr(d, k), jnp.float32) for k in host.state)
    out = jax.pure_callback(functools.partial(host.run, nstep), result, *args, vmap_method="broadcast_all")
    return d.replace(**dict(zip(host.fields, out)))


def forward(m: mujoco.MjModel, d: CData) -> CData:
    """`mj_forward`: the derived fields for `d`'s state (its state unchanged)."""
    return _call(m, d, 0)


def step(m: mujoco.MjModel, d: CData, nstep: int = 1) -> CData:
    """`nstep` x `mj_step` with `d.ctrl` held fixed."""
    if nstep < 1:
        raise ValueError(f"cphysics.step: nstep must be >= 1, got {nstep}")
    return _call(m, d, nstep)
