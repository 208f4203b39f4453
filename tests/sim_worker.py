"""Run in a subprocess by tests/test_sim.py: MJX on CPU needs XLA_FLAGS set before jax is imported
(`--xla_cpu_use_fusion_emitters=false`, SIM-NOTES), which the pytest process cannot do. Prints JSON."""

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np


def expert_rollouts(name: str, n: int, seed: int):
    from mint_jax.sim.env import TabletopEnv

    env = TabletopEnv(name)

    def rollout(rng):
        s = env.reset(rng)

        def body(s, _):
            a, info, lab = env.expert(s)
            s = env.step(s.replace(info=info), a)
            return s, lab

        s, labels = jax.lax.scan(body, s, None, length=env.task.horizon)
        return s.info["success"], labels

    succ, labels = jax.jit(jax.vmap(rollout))(jax.random.split(jax.random.PRNGKey(seed), n))
    return {"success": np.asarray(succ).tolist(), "phases_seen": sorted(set(np.asarray(labels).ravel().tolist()))}


def mjx_vs_c(steps: int = 12):
    """Same model, same fixed arm controls (no contact): MJX and MuJoCo C qpos trajectories.

    The servo targets move by ~2 mrad per control step, so no actuator reaches its force limit: when
    the wrist servos (forcerange +-12) saturate, MJX and MuJoCo C differ under implicitfast by up to
    ~1e-2 rad within a few steps (measured here), so agreement is only claimed for unclamped motion."""
    from mujoco import mjx

    from mint_jax.sim import control
    from mint_jax.sim.env import TabletopEnv, mujoco_c_rollout

    env = TabletopEnv("lift")
    s = env.reset(jax.random.PRNGKey(0))
    q0 = np.asarray(s.pipeline_state.qpos)
    rng = np.random.default_rng(0)
    ctrls = np.concatenate([q0[:7] + np.cumsum(rng.normal(scale=0.002, size=(steps, 7)), 0),
                            np.full((steps, 1), 255.0)], 1).astype(np.float32)
    mx = env.mjx_model
    d = s.pipeline_state

    def body(d, c):
        d = d.replace(ctrl=c)
        d = jax.lax.fori_loop(0, control.SUBSTEPS, lambda _, x: mjx.step(mx, x), d)
        return d, d.qpos

    _, qs = jax.jit(lambda d, c: jax.lax.scan(body, d, c))(d, jnp.asarray(ctrls))
    ref = mujoco_c_rollout(env, q0, ctrls)
    diff = np.abs(np.asarray(qs) - ref)
    return {"max_abs_qpos_diff": float(diff.max()), "arm_diff": float(diff[:, :7].max()),
            "finger_diff": float(diff[:, 7:9].max()), "cube_diff": float(diff[:, 9:].max()),
            "arm_motion": float(np.abs(ref[-1, :7] - q0[:7]).max())}


if __name__ == "__main__":
    what = sys.argv[1]
    if what == "experts":
        out = {t: expert_rollouts(t, int(sys.argv[2]), int(sys.argv[3])) for t in sys.argv[4].split(",")}
    elif what == "agreement":
        out = mjx_vs_c()
    else:
        raise SystemExit(f"unknown check {what}")
    print("RESULT " + json.dumps(out))
