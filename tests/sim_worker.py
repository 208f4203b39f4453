"""Run in a subprocess by tests/test_sim.py: MJX on CPU needs XLA_FLAGS set before jax is imported
(`--xla_cpu_use_fusion_emitters=false`, SIM-NOTES), which the pytest process cannot do. Prints JSON."""

import json
import sys

import jax
import jax.numpy as jnp
import numpy as np


def experts(n: int, seed: int, names: list, out: str, impl: str = "auto"):
    """Expert episodes of every task in one program (sim/demos.py) on physics `impl`; the first two successful
    episodes of each task are also written as RLDS to `out` (plus their arrays in `out/episodes.npz`)."""
    from mint_jax.sim import demos

    batch = max(8, min(64, n * len(names)))
    eps, stats = demos.collect(names, n, seed=seed, batch_envs=batch, progress=False, impl=impl)
    phases = {}
    for e in eps:
        phases.setdefault(e.task, set()).update(np.unique(e.phase).tolist())
    keep = []
    for name in names:
        keep += [e for e in eps if e.task == name][:2]
    demos.write_demos(keep, out, num_shards=2)
    np.savez(
        f"{out}/episodes.npz",
        **{f"{i}_{k}": getattr(e, k) for i, e in enumerate(keep) for k in ("state", "action", "phase")},
        tasks=np.array([e.task for e in keep]),
    )
    return {"stats": stats, "phases_seen": {k: sorted(v) for k, v in phases.items()}, "written": len(keep)}


def noisy(n: int, seed: int, noise: float):
    """The same expert episodes of 'lift' collected clean and DART-style (`collect(noise=...)`)."""
    from mint_jax.sim import demos

    out = {}
    for name, sigma in (("clean", 0.0), ("noisy", noise)):
        eps, stats = demos.collect(["lift"], n, seed=seed, batch_envs=n, progress=False, noise=sigma)
        out[name] = {
            "stats": stats["lift"],
            "state": [e.state.tolist() for e in eps],
            "action": [e.action.tolist() for e in eps],
        }
    return out


def mjx_vs_c(steps: int = 12):
    """Same model, same fixed arm controls (no contact): MJX and MuJoCo C qpos trajectories.

    The servo targets move by ~2 mrad per control step, so no actuator reaches its force limit: when
    the wrist servos (forcerange +-12) saturate, MJX and MuJoCo C differ under implicitfast by up to
    ~1e-2 rad within a few steps (measured here), so agreement is only claimed for unclamped motion."""
    from mujoco import mjx

    from mint_jax.sim import control
    from mint_jax.sim.env import TabletopEnv, mujoco_c_rollout

    env = TabletopEnv("lift")
    s = jax.jit(env.reset)(jax.random.PRNGKey(0))  # eager, mjx.forward dispatches (and compiles) op by op
    q0 = np.asarray(s.pipeline_state.qpos)
    rng = np.random.default_rng(0)
    ctrls = np.concatenate(
        [q0[:7] + np.cumsum(rng.normal(scale=0.002, size=(steps, 7)), 0), np.full((steps, 1), 255.0)], 1
    ).astype(np.float32)
    mx = env.mjx_model
    d = s.pipeline_state

    def body(d, c):
        d = d.replace(ctrl=c)
        d = jax.lax.fori_loop(0, control.SUBSTEPS, lambda _, x: mjx.step(mx, x), d)
        return d, d.qpos

    _, qs = jax.jit(lambda d, c: jax.lax.scan(body, d, c))(d, jnp.asarray(ctrls))
    ref = mujoco_c_rollout(env, q0, ctrls)
    diff = np.abs(np.asarray(qs) - ref)
    from mint_jax.sim import scene

    # MJX's static contact slots: the default scene's, and the scene capped at 12 contacts
    capped = mjx.make_data(mjx.put_model(scene.build_model(12, -1)))
    return {
        "max_abs_qpos_diff": float(diff.max()),
        "arm_diff": float(diff[:, :7].max()),
        "finger_diff": float(diff[:, 7:9].max()),
        "cube_diff": float(diff[:, 9:].max()),
        "arm_motion": float(np.abs(ref[-1, :7] - q0[:7]).max()),
        "contacts": int(d._impl.contact.dist.shape[0]),
        "contacts_capped": int(capped._impl.contact.dist.shape[0]),
        "max_contact_points": scene.MAX_CONTACT_POINTS,
    }


def warp_vs_c(steps: int = 3):
    """MJX's Warp backend (`TabletopEnv(impl='warp')`) against MuJoCo C, one control step at a time from the
    Warp state with the controller's own servo targets, on an action that saturates the wrist servos (where
    MJX-JAX drifts, `mjx_vs_c`); then `TabletopEnv.where` on a batch of two Warp states and one evaluator
    segment of a tiny random policy on Warp."""
    import mujoco

    from mint_jax.eval.mjx import EvalConfig, Evaluator
    from mint_jax.policy.api import Policy
    from mint_jax.policy.weights import init_policy_params
    from mint_jax.sim import control
    from mint_jax.sim.env import TabletopEnv
    from mint_jax.tokenizer.config import SDATConfig
    from mint_jax.tokenizer.model import SDAT
    from tests.tiny import sim_policy_config

    out = {}
    action = jnp.array([0.01, 0.01, -0.01, 0.0, 0.0, 0.0, 1.0])
    for impl in ("warp", "jax"):
        env = TabletopEnv("lift", impl=impl, max_envs=2)
        m = env.mj_model
        s = jax.jit(env.reset)(jax.random.PRNGKey(0))
        step = jax.jit(env.step)
        ctrl_of = jax.jit(lambda d, env=env: control.arm_ctrl(env.mjx_model, d, env.ids, action))
        worst = 0.0
        for _ in range(steps):
            d = s.pipeline_state
            md = mujoco.MjData(m)
            md.qpos[:], md.qvel[:], md.ctrl[:] = np.asarray(d.qpos), np.asarray(d.qvel), np.asarray(ctrl_of(d))
            md.mocap_pos[:] = np.asarray(d.mocap_pos)
            for _ in range(control.SUBSTEPS):
                mujoco.mj_step(m, md)
            s = step(s, action)
            worst = max(worst, float(np.abs(np.asarray(s.pipeline_state.qpos) - md.qpos).max()))
        out[f"{impl}_vs_c"] = worst
    env = TabletopEnv(["lift", "push"], impl="warp", max_envs=2)
    both = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(1), 2), jnp.arange(2))
    fresh = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(2), 2), jnp.arange(2))
    mixed = env.where(jnp.array([True, False]), fresh, both)
    q = lambda st: np.asarray(st.pipeline_state.qpos)  # noqa: E731
    out["where_picks"] = bool(
        np.array_equal(q(mixed)[0], q(fresh)[0])
        and np.array_equal(q(mixed)[1], q(both)[1])
        and not np.array_equal(q(fresh)[0], q(both)[0])
    )
    shared = [a.shape for a in jax.tree.leaves(both.pipeline_state) if a.ndim and a.shape[0] != 2]
    out["leaves_without_env_axis"] = len(shared)
    pcfg = sim_policy_config()
    scfg = SDATConfig()
    pp = init_policy_params(pcfg, jax.random.PRNGKey(0), load_pretrained=False)
    tp = SDAT(scfg).init(jax.random.PRNGKey(1), jnp.zeros((1, scfg.horizon, scfg.action_dim)))["params"]
    ev = Evaluator(
        Policy(pp, tp, pcfg, scfg),
        EvalConfig(tasks=("lift", "push"), num_envs=2, episodes_per_task=1, segment=4, replan_every=2, impl="warp"),
    )
    carry = jax.block_until_ready(ev.segment(ev.init_carry(0)))
    out["eval_steps"] = int(np.asarray(carry[0].info["t"]).min())
    out["eval_finite"] = bool(np.isfinite(np.asarray(carry[0].obs)).all())
    return out


if __name__ == "__main__":
    what = sys.argv[1]
    if what == "experts":
        out = experts(int(sys.argv[2]), int(sys.argv[3]), sys.argv[4].split(","), sys.argv[5], *sys.argv[6:7])
    elif what == "noise":
        out = noisy(int(sys.argv[2]), int(sys.argv[3]), float(sys.argv[4]))
    elif what == "agreement":
        out = mjx_vs_c()
    elif what == "warp":
        out = warp_vs_c()
    else:
        raise SystemExit(f"unknown check {what}")
    print("RESULT " + json.dumps(out))
