"""MJX rollout throughput: physics alone, and with a MINT-30M policy in the loop, vs plain MuJoCo C.

What it measures (one env-step = one 20 Hz control step = 10 physics steps of 5 ms)
    physics     `vmap(env.step)` over N environments of the default suite (lift/place/push/stack),
                `lax.scan` over `--segment` steps per call, a fixed action; no policy; once per
                `--contact-caps` variant (MJX's max_contact_points / max_geom_pairs, `sim/scene.py`)
    policy      the evaluation loop of `mint eval mjx` (`eval/mjx.py`): every `--replan-every`
                steps the policy generates a chunk for all N envs (context prefill + 3 cached scale
                steps + SDAT decode); every step the intent ensembler blends, the env steps,
                finished episodes auto-reset
    mujoco_c    plain MuJoCo C `mj_step` of the same model, one thread, same control rate

The policy is MINT-30M's transformer (8 layers, width 256, 12 heads x 32, MLP 1024, FiLM, scales
1/2/4, codebook 512 x 32) on the sim's observation: the 16-D state and the instruction as byte
tokens in the context (no cameras: MJX renders none in the loop), with the released SDAT (H = 16);
random weights (speed does not depend on them), fp32 or `--dtype bfloat16` matmuls. Compilation is
timed separately and excluded; each figure is the median over `--repeats` timed calls after one
warm-up call. Progress on stderr, one JSON line on stdout.

On CPU (jax 0.10) MJX needs XLA_FLAGS=--xla_cpu_use_fusion_emitters=false, set here (`sim/flags.py`),
and small N: XLA:CPU deadlocked on MJX rollouts of 1,024 envs x 100 steps (SIM-NOTES).

Run
    python benchmarks/mjx_rollout.py                      # N = 1, 64, 1024, 4096, 8192 (a GPU)
    python benchmarks/mjx_rollout.py --quick              # CPU: N = 1, 16, 64, small segments
    python benchmarks/mjx_rollout.py --quick --impl c     # the same with MuJoCo C as the physics
    python benchmarks/mjx_rollout.py --sizes 4096 --contact-caps none,12,12:3 --replan-every 1,4
"""

from __future__ import annotations

import pathlib
import sys

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from mint_jax.sim.flags import cpu_mjx_flags  # noqa: E402  (imports no jax)

cpu_mjx_flags()

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def policy_for(quick: bool, dtype: str, which: str = "mint30m", layer_unroll: int | None = None):
    from mint_jax.policy.api import Policy
    from mint_jax.policy.config import ContextConfig, PolicyConfig
    from mint_jax.policy.weights import init_policy_params
    from mint_jax.sim.tasks import STATE_DIM
    from mint_jax.tokenizer.config import SDATConfig
    from mint_jax.tokenizer.model import SDAT

    ctx = ContextConfig(vision="none", text="bytes", max_text_len=48, state_dim=STATE_DIM)
    scfg = SDATConfig()
    if quick:
        pcfg = PolicyConfig(context=ctx, width=64, depth=2, num_heads=4, head_dim=16, mlp_dim=128, dtype=dtype)
    elif which == "mint30m_sim":  # the quickstart's policy and tokenizer
        import dataclasses

        from mint_jax.configs.policy import mint30m_sim
        from mint_jax.configs.tokenizer import sdat_sim

        pcfg = dataclasses.replace(mint30m_sim().policy, dtype=dtype)
        scfg = sdat_sim().sdat
    else:
        from mint_jax.configs.policy import mint30m_policy

        pcfg = mint30m_policy(context=ctx, dtype=dtype)
    pp = init_policy_params(pcfg, jax.random.PRNGKey(0), load_pretrained=False)
    tp = jax.jit(SDAT(scfg).init)(jax.random.PRNGKey(1), jnp.zeros((1, scfg.horizon, scfg.action_dim)))["params"]
    n = sum(x.size for x in jax.tree.leaves(pp))
    return Policy(pp, tp, pcfg, scfg, layer_unroll=layer_unroll), n


def timed(fn, carry, repeats: int):
    """(compile + first call s, median s per call, carry)."""
    t0 = time.perf_counter()
    carry = jax.block_until_ready(fn(carry))
    first = time.perf_counter() - t0
    carry = jax.block_until_ready(fn(carry))  # warm-up
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        carry = jax.block_until_ready(fn(carry))
        ts.append(time.perf_counter() - t0)
    return first, statistics.median(ts), carry


def physics(env, n: int, segment: int, repeats: int):
    act = jnp.zeros((n, 7)).at[:, 6].set(1.0)

    def seg(s):
        return jax.lax.scan(lambda s, _: (jax.vmap(env.step)(s, act), None), s, None, length=segment)[0]

    fn = jax.jit(seg, donate_argnums=0)
    tid = jnp.arange(n, dtype=jnp.int32) % len(env.tasks)
    s = jax.device_put(jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n), tid), jax.devices()[0])
    first, sec, _ = timed(fn, s, repeats)
    return {"compile_and_first_s": round(first, 2), "s_per_call": sec, "env_steps_per_s": n * segment / sec}


def with_policy(policy, env, n: int, segment: int, repeats: int, replan_every: int):
    from mint_jax.eval.mjx import EvalConfig, Evaluator

    cfg = EvalConfig(
        num_envs=n,
        env_batch=n,
        episodes_per_task=max(1, n // 4),
        segment=segment,
        record_envs=1,
        replan_every=replan_every,
    )
    ev = Evaluator(policy, cfg, env=env)
    first, sec, _ = timed(ev.segment, ev.init_carry(0), repeats)
    steps = n * cfg.steps_per_call
    return {
        "compile_and_first_s": round(first, 2),
        "s_per_call": sec,
        "env_steps_per_s": steps / sec,
        "policy_calls_per_s": steps / replan_every / sec,
    }


def full_evaluation(policy, env, n: int, episodes: int, replan_every: int, segment: int):
    """`mint eval mjx`'s whole run (`Evaluator.run`): `episodes` episodes over the suite's tasks on n envs,
    wall time with and without the first call's compilation."""
    from mint_jax.eval.mjx import EvalConfig, Evaluator

    per_task = max(1, episodes // len(env.tasks))
    cfg = EvalConfig(
        num_envs=n, env_batch=n, episodes_per_task=per_task, segment=segment, record_envs=1, replan_every=replan_every
    )
    t0 = time.perf_counter()
    ev = Evaluator(policy, cfg, env=env)
    res = ev.run(progress=False)
    wall = time.perf_counter() - t0
    t = res["timing"] if "timing" in res else {}
    return {
        "episodes": per_task * len(env.tasks),
        "wall_s": round(wall, 2),
        "timing": t,
        "average_success": res.get("average_success"),
    }


def policy_parts(policy, n: int, repeats: int):
    """The policy's own cost per call at batch n (no env), split as `policy/decode.py` runs it: the whole
    `generate`, the context encoding + prefill, the K cached scale steps + sampling, the SDAT decoder."""
    from mint_jax.policy import decode
    from mint_jax.policy.observation import tokenize_prompts, trim_text_padding
    from mint_jax.sim.tasks import DEFAULT_SUITE, get_task
    from mint_jax.tokenizer.model import SDAT

    model, sdat, params, cfg = policy.model, policy.sdat, policy.params, policy.cfg
    obs = {"state": jax.random.normal(jax.random.PRNGKey(0), (n, cfg.context.state_dim))}
    padded = None
    if cfg.context.text != "none":
        # as the evaluator: the padding past the longest prompt trimmed (`observation.trim_text_padding`);
        # `padded_*` below: the same with the prompts padded to max_text_len (before 2026-12-22)
        full = tokenize_prompts(cfg.context, [get_task(t).instruction for t in DEFAULT_SUITE])
        ids, mask = trim_text_padding(*full)
        tid = np.arange(n) % len(DEFAULT_SUITE)
        obs["text_ids"], obs["text_mask"] = jnp.asarray(ids[tid]), jnp.asarray(mask[tid])
        padded = {**obs, "text_ids": jnp.asarray(full[0][tid]), "text_mask": jnp.asarray(full[1][tid])}
        log(f"[policy parts N={n}] language tokens {full[0].shape[1]} -> {ids.shape[1]} (trimmed)")
    rng = jax.random.PRNGKey(1)
    g = decode.GREEDY
    ctx = jax.jit(lambda p, o: decode.prefill_context(model, p, o))(params, obs)
    dec = jax.jit(lambda p, c: decode.decode_scales(model, sdat, p, c, rng, g, []))
    fhat = dec(params, ctx)["fhat"]
    tp = {"params": params["tokenizer"]}
    progs = {
        "generate": (
            jax.jit(lambda p, o: decode.generate(model, sdat, p, o, rng, sampling=g)["actions"]),
            (params, obs),
        ),
        "context_prefill": (jax.jit(lambda p, o: decode.prefill_context(model, p, o)[2]), (params, obs)),
        "scales_and_sdat": (jax.jit(lambda p, c: dec(p, c)["actions"]), (params, ctx)),
        "sdat_decoder": (jax.jit(lambda t, f: sdat.apply(t, f, method=SDAT.decode_latent)), (tp, fhat)),
    }
    if padded is not None:
        progs["padded_generate"] = (progs["generate"][0], (params, padded))
        progs["padded_context_prefill"] = (progs["context_prefill"][0], (params, padded))
    out = {}
    for name, (fn, args) in progs.items():
        _, sec, _ = timed(lambda _, fn=fn, args=args: fn(*args), None, max(repeats, 5))
        out[name] = {"ms_per_call": 1e3 * sec, "us_per_env": 1e6 * sec / n}
        log(f"[policy parts N={n}] {name}: {out[name]['ms_per_call']:.2f} ms per call")
    return out


def caps_env(spec: str, impl: str = "jax", max_envs: int = 8192):
    """'none' | 'P' | 'P:G' -> TabletopEnv of the default suite with max_contact_points P, max_geom_pairs G
    (MJX-JAX only: Warp ignores both and allocates `env.CONTACTS_PER_ENV` contacts per env)."""
    from mint_jax.sim import env as sim_env
    from mint_jax.sim.tasks import DEFAULT_SUITE

    p, g = (-1, -1) if spec == "none" else (tuple(int(x) for x in spec.split(":")) + (-1,))[:2]
    env = sim_env.TabletopEnv(DEFAULT_SUITE, max_contact_points=p, max_geom_pairs=g, impl=impl, max_envs=max_envs)
    if impl == "c":
        return env, {"impl": impl}
    if impl == "warp":
        return env, {
            "impl": impl,
            "naconmax": max_envs * sim_env.CONTACTS_PER_ENV,
            "njmax": sim_env.CONSTRAINTS_PER_ENV,
        }
    from mujoco import mjx

    d = mjx.make_data(env.mjx_model)
    return env, {
        "impl": impl,
        "max_contact_points": p,
        "max_geom_pairs": g,
        "contacts": int(d._impl.contact.dist.shape[0]),
        "constraint_rows": int(d._impl.efc_J.shape[0]),
    }


def mujoco_c(env, seconds: float):
    from mint_jax.sim import control

    m = env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(jax.device_get(env._home))
    d.ctrl[: control.ARM] = d.qpos[: control.ARM]
    mujoco.mj_forward(m, d)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(control.SUBSTEPS):
            mujoco.mj_step(m, d)
        n += 1
    dt = time.perf_counter() - t0
    return {"env_steps_per_s": n / dt, "physics_steps_per_s": n * control.SUBSTEPS / dt, "threads": 1}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default=None, help="comma-separated N (default 1,64,1024,4096,8192; quick 1,16,64)")
    ap.add_argument("--segment", type=int, default=None, help="control steps per jitted call (default 20; quick 10)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--dtype", default="float32", choices=("float32", "bfloat16"))
    ap.add_argument("--skip-policy", action="store_true")
    ap.add_argument("--skip-physics", action="store_true")
    ap.add_argument(
        "--policy",
        default="mint30m",
        choices=("mint30m", "mint30m_sim"),
        help="mint30m: MINT-30M with the instruction as context tokens; mint30m_sim: the "
        "quickstart's 1M-parameter policy (instruction as FiLM only) and its SDAT",
    )
    ap.add_argument("--quick", action="store_true", help="CPU smoke sizes and a tiny policy")
    ap.add_argument(
        "--mujoco-c-seconds", type=float, default=None, help="MuJoCo C baseline duration (default 5; quick 2)"
    )
    ap.add_argument(
        "--policy-parts",
        action="store_true",
        help="also time the policy alone at each N: generate, context + prefill, scales, SDAT decoder",
    )
    ap.add_argument(
        "--contact-caps",
        default="none",
        help="comma-separated MJX collision caps to time the physics with: none | P | P:G "
        "(max_contact_points P, max_geom_pairs G), e.g. none,12,12:3",
    )
    ap.add_argument(
        "--policy-caps", default=None, help="caps of the policy runs (default: the first of --contact-caps)"
    )
    ap.add_argument(
        "--impl",
        default="jax",
        choices=("jax", "warp", "c"),
        help="physics: jax (MJX), warp (MuJoCo Warp kernels; needs warp-lang) or c (MuJoCo C from the jitted loop, "
        "`sim/cphysics.py`; contact caps do not apply)",
    )
    ap.add_argument(
        "--layer-unroll",
        type=int,
        default=None,
        help="the policy's PolicyConfig.layer_unroll (1: layer loops; default: none on accelerators, as `Policy`)",
    )
    ap.add_argument(
        "--episodes",
        type=int,
        default=0,
        help="also run `mint eval mjx`'s whole evaluation of this many episodes at the largest N (first replan)",
    )
    ap.add_argument(
        "--replan-every",
        default="1",
        help="comma-separated control steps per policy call in the policy runs (the reference: 4); "
        "none: no policy-in-the-loop runs",
    )
    args = ap.parse_args()

    sizes = [int(x) for x in (args.sizes or ("1,16,64" if args.quick else "1,64,1024,4096,8192")).split(",")]
    segment = args.segment or (10 if args.quick else 20)
    variants = args.contact_caps.split(",")
    policy_caps = args.policy_caps or variants[0]
    replans = [] if args.replan_every == "none" else [int(x) for x in args.replan_every.split(",")]
    if args.impl == "warp":
        import warp

        warp.config.quiet = True  # its banner goes to stdout, which carries the JSON line
    envs = {v: caps_env(v, args.impl, max(sizes)) for v in dict.fromkeys(variants + [policy_caps])}
    env = envs[policy_caps][0]
    dev = jax.devices()[0]
    out = {
        "benchmark": "mjx_rollout",
        "device": dev.device_kind,
        "platform": dev.platform,
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
        "impl": args.impl,
        "python": platform.python_version(),
        "segment": segment,
        "dtype": args.dtype,
        "policy_preset": args.policy,
        "substeps_per_env_step": 10,
        "quick": args.quick,
        "contact_caps": {v: info for v, (_, info) in envs.items()},
        "policy_caps": policy_caps,
        "replan_every": replans,
    }
    log(f"[mjx_rollout] {dev.device_kind}: MuJoCo C baseline ...")
    out["mujoco_c"] = mujoco_c(env, args.mujoco_c_seconds or (2.0 if args.quick else 5.0))
    log(f"[mujoco_c] {out['mujoco_c']['env_steps_per_s']:,.0f} env-steps/s")
    policy = None
    if not args.skip_policy:
        policy, n_params = policy_for(args.quick, args.dtype, args.policy, args.layer_unroll)
        out["layer_unroll"] = policy.cfg.layer_unroll
        out["policy_params"] = n_params
    out["physics"], out["policy"] = {}, {}
    # physics[caps][N], policy[replan_every][N]
    for n in sizes:
        for v in variants if not args.skip_physics else ():
            try:
                r = physics(envs[v][0], n, segment, args.repeats)
                log(
                    f"[physics caps={v} N={n}] {r['env_steps_per_s']:,.0f} env-steps/s "
                    f"(compile {r['compile_and_first_s']} s)"
                )
            except Exception as e:  # e.g. out of memory at the largest N: keep the other figures
                r = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
                log(f"[physics caps={v} N={n}] failed: {e}")
            out["physics"].setdefault(v, {})[str(n)] = r
        if args.policy_parts and policy is not None:
            out.setdefault("policy_parts", {})[str(n)] = policy_parts(policy, n, args.repeats)
        for k in replans if policy is not None else ():
            try:
                r = with_policy(policy, env, n, segment, args.repeats, k)
                log(
                    f"[policy caps={policy_caps} replan={k} N={n}] {r['env_steps_per_s']:,.0f} env-steps/s "
                    f"(compile {r['compile_and_first_s']} s)"
                )
            except Exception as e:
                r = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
                log(f"[policy replan={k} N={n}] failed: {e}")
            out["policy"].setdefault(str(k), {})[str(n)] = r
        print(json.dumps(out), file=sys.stderr, flush=True)  # partial results survive a timeout
    if args.episodes and policy is not None and replans:
        n, k = max(sizes), replans[0]
        log(f"[evaluation] {args.episodes} episodes on {n} envs, replan every {k} ...")
        r = full_evaluation(policy, env, n, args.episodes, k, segment)
        log(f"[evaluation] {r['episodes']} episodes in {r['wall_s']} s (timing {r['timing']})")
        out["evaluation"] = {"num_envs": n, "replan_every": k, **r}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
