"""MINT-30M inference latency and throughput: context encoding + prefill, then per-scale decoding.

What it measures
    The `mint30m_libero` policy (8 layers, width 256, 12 heads x 32, MLP 1024, FiLM; two 224x224
    cameras through the small conv encoder -> 2 x 196 tokens, a 128-byte prompt, one state token:
    C = 521 context tokens) with the released SDAT (H = 16, codebook 512 x 32, scales 1/2/4), random
    parameters (speed does not depend on the weights), per compute dtype (fp32; bf16 matmuls with
    fp32 params, softmax and norms) and batch size:

        total      observation -> action chunk: `generate` (one jitted program)
        context    encode the observation + prefill the KV cache (one jitted program)
        scales     everything after the prefill: K cached transformer steps + sampling + SDAT decode
        scale_k    one cached step of scale k alone (transformer on n_k tokens against the cache,
                   head, top-k sampling, f_hat update), k = 1..K

    Sampling is MINT-Light's top-k 3. At batch 1 each call is timed on its own (dispatch, run,
    `block_until_ready`): the median is the latency a robot sees. At larger batches the figure is
    throughput: chunks per second from back-to-back calls.

Measurement: every program is compiled first (`lower().compile()`, time reported, never timed),
warmed up, then timed `--repeats` times; medians. Inputs are random uint8 images / states / byte
prompts, rotated among 3 sets. Progress on stderr; stdout gets one JSON line. No TensorFlow.

Run
    python benchmarks/policy_latency.py                  # batches 1 and 256, fp32 + bf16
    python benchmarks/policy_latency.py --quick          # CPU smoke run (tiny sizes)
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import statistics
import sys
import time

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mint_jax.models.byte_text import encode_texts  # noqa: E402
from mint_jax.policy import decode  # noqa: E402
from mint_jax.policy import sampling as smp  # noqa: E402
from mint_jax.policy.config import ContextConfig, PolicyConfig  # noqa: E402
from mint_jax.policy.model import MintPolicy  # noqa: E402
from mint_jax.tokenizer.config import SDATConfig  # noqa: E402
from mint_jax.tokenizer.model import SDAT  # noqa: E402

N_SETS = 3


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def configs(quick: bool, dtype: str):
    if quick:
        ctx = ContextConfig(image_size=(64, 64), patch=16, vision_width=32, max_text_len=32, state_dim=8)
        pol = PolicyConfig(context=ctx, width=64, depth=2, num_heads=4, head_dim=16, mlp_dim=128, dtype=dtype)
        return pol, SDATConfig()
    from mint_jax.configs.policy import mint30m_policy

    return mint30m_policy(dtype=dtype), SDATConfig()


def observations(cfg: PolicyConfig, batch: int, seed: int):
    rng = np.random.default_rng(seed)
    ctx = cfg.context
    h, w = ctx.image_size
    words = ["pick", "up", "the", "black", "bowl", "and", "place", "it", "on", "plate", "drawer", "open"]
    prompts = [" ".join(rng.choice(words, 12))[: ctx.max_text_len] for _ in range(batch)]
    ids, mask = encode_texts(prompts, ctx.max_text_len)
    obs = {
        "images": {c: rng.integers(0, 256, (batch, h, w, 3), dtype=np.uint8) for c in ctx.cameras},
        "image_masks": {c: np.ones((batch,), bool) for c in ctx.cameras},
        "state": rng.normal(size=(batch, ctx.state_dim)).astype(np.float32),
        "text_ids": ids,
        "text_mask": mask,
    }
    return jax.device_put(obs)


def time_calls(fn, inputs, *, repeats: int, warmup: int, per_call: bool, min_time: float):
    """Median seconds per call. per_call: each call blocked on its own; else back-to-back batches."""
    for i in range(warmup):
        jax.block_until_ready(fn(*inputs[i % len(inputs)]))
    if per_call:
        ts = []
        for i in range(repeats):
            args = inputs[i % len(inputs)]
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            ts.append(time.perf_counter() - t0)
        return statistics.median(ts), ts
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*inputs[0]))
    one = time.perf_counter() - t0
    n = max(1, int(min_time / max(one, 1e-6)))
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = None
        for i in range(n):
            # keep only the newest output alive (a KV cache per call adds up: holding all of them ran
            # an H100 out of memory at batch 256); calls run in order, so the last one done = all done
            out = fn(*inputs[i % len(inputs)])
        jax.block_until_ready(out)
        ts.append((time.perf_counter() - t0) / n)
    return statistics.median(ts), ts


def build(pcfg, scfg):
    policy, sdat = MintPolicy(pcfg), SDAT(scfg)
    from mint_jax.policy.weights import init_policy_params

    pp = init_policy_params(pcfg, jax.random.PRNGKey(0), load_pretrained=False)
    tp = jax.jit(sdat.init)(jax.random.PRNGKey(1), jnp.zeros((1, scfg.horizon, scfg.action_dim)))["params"]
    return policy, sdat, {"policy": pp, "tokenizer": tp}


def programs(policy, sdat, sampling):
    """name -> (jitted fn, how to build its inputs from (params, obs, rng))."""
    cfg = policy.cfg

    def total(params, obs, rng):
        return decode.generate(policy, sdat, params, obs, rng, sampling=sampling)["actions"]

    def context(params, obs):
        return decode.prefill_context(policy, params, obs)

    def scales(params, ctx, rng):
        return decode.decode_scales(policy, sdat, params, ctx, rng, sampling, [])["actions"]

    def scale_step(k):
        def fn(params, ctx, x, fhat, rng):
            valid, cond, cache = ctx
            pp, tp = {"params": params["policy"]}, {"params": params["tokenizer"]}
            x = policy.apply(pp, k, x, method=MintPolicy.embed_scale)
            logits, _, cache = policy.apply(pp, k, x, valid, cond, cache, method=MintPolicy.decode_scale)
            idx = smp.sample_tokens(logits, rng, method=sampling.method, top_k=sampling.top_k)
            return sdat.apply(tp, k, fhat, idx, method=SDAT.accumulate), cache

        return fn

    progs = {"total": jax.jit(total), "context": jax.jit(context), "scales": jax.jit(scales)}
    for k in range(cfg.num_scales):
        progs[f"scale_{k + 1}"] = jax.jit(scale_step(k))
    return progs


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--batches", default="1,256")
    p.add_argument("--dtypes", default="fp32,bf16")
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--min-time", type=float, default=0.2)
    args = p.parse_args()
    repeats = args.repeats or (5 if args.quick else 50)
    batches = [int(b) for b in args.batches.split(",")] if not args.quick else [1, 8]
    dtypes = {"fp32": "float32", "bf16": "bfloat16"}
    sampling = decode.SamplingConfig()
    dev = jax.devices()[0]
    results, meta = [], {}
    for dname in args.dtypes.split(","):
        pcfg, scfg = configs(args.quick, dtypes[dname])
        policy, sdat, params = build(pcfg, scfg)
        n_params = int(sum(x.size for x in jax.tree.leaves(params["policy"])))
        progs = programs(policy, sdat, sampling)
        for b in batches:
            obs_sets = [observations(pcfg, b, s) for s in range(N_SETS)]
            rngs = [jax.random.PRNGKey(10 + s) for s in range(N_SETS)]
            ctxs = [jax.block_until_ready(progs["context"](params, o)) for o in obs_sets]
            c = int(ctxs[0][0].shape[1])
            meta = {"context_tokens": c, "action_tokens": pcfg.num_action_tokens, "policy_params": n_params}
            # inputs of each scale step: the true cache / f_hat / inputs of a real decode
            fh0 = jnp.zeros((b, scfg.latent_len, scfg.code_dim))
            pp = {"params": params["policy"]}
            x1 = policy.apply(pp, ctxs[0][1], method=MintPolicy.start_inputs)
            step_inputs = {1: [(params, ctx, x1, fh0, r) for ctx, r in zip(ctxs, rngs)]}
            fhat, cache = progs["scale_1"](params, ctxs[0], x1, fh0, rngs[0])
            for k in range(1, pcfg.num_scales):
                z = sdat.apply({"params": params["tokenizer"]}, k - 1, fhat, method=SDAT.scale_input)
                xk = policy.apply(pp, z, method=MintPolicy.code_inputs)
                ctx_k = (ctxs[0][0], ctxs[0][1], cache)
                step_inputs[k + 1] = [(params, ctx_k, xk, fhat, r) for r in rngs]
                fhat, cache = progs[f"scale_{k + 1}"](params, ctx_k, xk, fhat, rngs[0])
            inputs = {
                "total": [(params, o, r) for o, r in zip(obs_sets, rngs)],
                "context": [(params, o) for o in obs_sets],
                "scales": [(params, ctx, r) for ctx, r in zip(ctxs, rngs)],
            }
            for k in range(pcfg.num_scales):
                inputs[f"scale_{k + 1}"] = step_inputs[k + 1]
            for name, fn in progs.items():
                t0 = time.perf_counter()
                fn.lower(*inputs[name][0]).compile()
                compile_s = time.perf_counter() - t0
                sec, runs = time_calls(
                    fn, inputs[name], repeats=repeats, warmup=args.warmup, per_call=(b == 1), min_time=args.min_time
                )
                r = {
                    "dtype": dname,
                    "batch": b,
                    "program": name,
                    "ms": round(sec * 1e3, 4),
                    "chunks_per_s": round(b / sec, 1),
                    "compile_s": round(compile_s, 2),
                    "spread_ms": [round(min(runs) * 1e3, 4), round(max(runs) * 1e3, 4)],
                    "statistic": "median single-call latency" if b == 1 else "median time per call, back-to-back",
                }
                results.append(r)
                log(
                    f"[{dname} B={b:<4} {name:<8}] {r['ms']:9.3f} ms  {r['chunks_per_s']:>10,.1f} chunks/s  "
                    f"(compile {compile_s:.1f}s)"
                )
    head = {}
    for r in results:
        if r["program"] in ("total", "context", "scales"):
            key = f"{r['program']}_{r['dtype']}_B{r['batch']}"
            head[key + ("_ms" if r["batch"] == 1 else "_chunks_per_s")] = (
                r["ms"] if r["batch"] == 1 else r["chunks_per_s"]
            )
    print(
        json.dumps(
            {
                "benchmark": "policy_latency",
                "device": dev.device_kind,
                "platform": dev.platform,
                "jax_version": jax.__version__,
                "python": platform.python_version(),
                "quick": args.quick,
                "config": {
                    "policy": "mint30m_libero" if not args.quick else "quick",
                    **meta,
                    "sampling": "top_k 3",
                    "scales": list(pcfg.scales),
                    "sdat": "released (H16, 512x32)",
                },
                "headline": head,
                "results": results,
            }
        )
    )


if __name__ == "__main__":
    main()
