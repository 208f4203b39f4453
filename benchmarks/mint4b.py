"""MINT-4B speed: inference latency at batch 1 (vision / prefix / per-scale decode / end to end) and the
training step (time, samples/s, tokens/s, MFU) at the largest batch that fits.

What it measures (random weights: speed does not depend on them; bf16 compute)
    MINT-4B = SigLIP So400m/14 + Gemma-2B prefix + Gemma-300M action expert (`policy/mint4b.py`), SDAT
    H = 16, codebook 512 x 32, scales [1, 2, 4] (7 action tokens). Settings:
        a   openpi's pi05_libero observation: three 224^2 camera slots, the third masked, a 200-token prompt
        b   two cameras, a 48-token prompt
    Inference (params cast to bf16, as openpi serves): each program compiled first (never timed), warmed
    up, then called `--repeats` times one by one with `block_until_ready`; medians:
        vision      SigLIP on every camera slot
        prefix      vision + the prompt embedding + the LLM over the prefix (-> KV cache)
        llm_prefix  the LLM over ready prefix embeddings alone
        scale_k     one cached decode step of scale k (expert on n_k tokens vs the cache, head, greedy)
        total       observation -> action chunk (`decode.generate`, greedy, SDAT decoder included)
    Training (fp32 master params, bf16 compute, AdamW, no EMA copy, Gemma remat `--train-remat`,
    the frozen SDAT encode inside the step, setting b's shapes unless --train-setting): the jitted
    train step with the state donated, for each batch in --train-batches until one does not fit;
    model FLOPs from `mint_jax/train/flops.py` (3x forward), MFU against the H100 datasheet peak
    (989.4 TFLOP/s dense bf16) and against a bf16 matmul measured in the same run.

Run
    python benchmarks/mint4b.py --what latency              # on the GPU
    python benchmarks/mint4b.py --what train --train-batches 8,16,32
    python benchmarks/mint4b.py --what latency --settings a --layer-unroll 1,27 --attention einsum,cudnn \
        --latency-batches 8,32 --parts llm_prefix,scales    # the inference levers, batch 8 / 32 throughput
    python benchmarks/mint4b.py --quick                     # CPU smoke run at the π0.5 fixture's sizes
Progress on stderr; stdout gets one JSON line.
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

from mint_jax.models import layer_stack  # noqa: E402
from mint_jax.models.paligemma import PaliGemma, prefix_attention, prefix_positions  # noqa: E402
from mint_jax.policy import decode  # noqa: E402
from mint_jax.policy.config import ContextConfig, PolicyConfig  # noqa: E402
from mint_jax.policy.mint4b import Mint4BPolicy, paligemma_config  # noqa: E402
from mint_jax.tokenizer.config import SDATConfig  # noqa: E402
from mint_jax.tokenizer.model import SDAT  # noqa: E402
from mint_jax.train import flops as fl  # noqa: E402

PARTS = ("vision", "vision_per_camera", "llm_prefix", "scales")  # timed besides `total` and `prefix`
CAMS = ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb")
SETTINGS = {"a": (3, 200, True), "b": (2, 48, False)}  # cameras, prompt tokens, third camera masked


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def policy_config(
    setting: str,
    quick: bool,
    dtype: str = "bfloat16",
    remat: str = "nothing_saveable",
    unroll: int = 1,
    attention: str = "einsum",
) -> PolicyConfig:
    n_cam, n_tok, _ = SETTINGS[setting]
    ctx = ContextConfig(
        vision="paligemma",
        cameras=CAMS[:n_cam],
        image_size=(224, 224),
        patch=14,
        text="bytes",
        max_text_len=n_tok,
        state_dim=32,
    )
    return PolicyConfig(
        context=ctx,
        backbone="paligemma",
        paligemma="dummy" if quick else "pi05",
        expert="dummy" if quick else "gemma_300m",
        scales=(1, 2, 4),
        codebook_size=512,
        code_dim=32,
        intent="codebook",
        dtype=dtype,
        remat=remat,
        layer_unroll=unroll,
        attention=attention,
    )


def observation(cfg: PolicyConfig, setting: str, batch: int, seed: int):
    rng = np.random.default_rng(seed)
    ctx = cfg.context
    masked = SETTINGS[setting][2]
    vocab = 2048 if cfg.paligemma == "dummy" else 257_152
    obs = {
        "images": {c: rng.integers(0, 256, (batch, 224, 224, 3), dtype=np.uint8) for c in ctx.cameras},
        "image_masks": {c: np.full((batch,), not (masked and i == 2)) for i, c in enumerate(ctx.cameras)},
        "text_ids": rng.integers(1, vocab, (batch, ctx.max_text_len)).astype(np.int32),
        "text_mask": np.ones((batch, ctx.max_text_len), bool),
    }
    return jax.device_put(obs)


def timed(fn, args_list, repeats: int, warmup: int = 3):
    for i in range(warmup):
        jax.block_until_ready(fn(*args_list[i % len(args_list)]))
    ts = []
    for i in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args_list[i % len(args_list)]))
        ts.append(time.perf_counter() - t0)
    return statistics.median(ts)


def traced(trace_dir, name: str, fn, args, calls: int = 5) -> dict:
    """`calls` calls of `fn(*args)` under `jax.profiler.trace` into TRACE_DIR/NAME, summarised by
    `trace_summary.py` (device busy / idle time, kernels by kind, the top kernels); {} without `trace_dir`."""
    if not trace_dir:
        return {}
    import trace_summary  # benchmarks/, on sys.path as this script's folder

    jax.block_until_ready(fn(*args))
    folder = pathlib.Path(trace_dir) / name
    with jax.profiler.trace(str(folder), create_perfetto_trace=True):
        for _ in range(calls):
            jax.block_until_ready(fn(*args))
    device = "/device:GPU:0" if jax.default_backend() == "gpu" else "/host:CPU"
    res = trace_summary.summarize(trace_summary.load_events(trace_summary.find_trace(folder)), device, calls, top=30)
    log(f"  trace {name}: " + json.dumps({k: v for k, v in res.items() if k not in ("top", "modules_ms")}))
    return res


def compile_s(fn, *args):
    t0 = time.perf_counter()
    fn.lower(*args).compile()
    return time.perf_counter() - t0


def matmul_peak(quick: bool) -> float:
    n = 1024 if quick else 8192
    a = jnp.ones((n, n), jnp.bfloat16)
    f = jax.jit(lambda x: x @ x)
    t = timed(f, [(a,)], repeats=5 if quick else 20)
    return 2 * n**3 / t


def init_params(cfg: PolicyConfig, setting: str):
    policy = Mint4BPolicy(cfg.replace(layer_unroll=1, attention="einsum"))  # the fastest init to compile
    obs = observation(cfg, setting, 1, 0)
    tf_in = jnp.zeros((1, cfg.num_action_tokens - cfg.scales[0], cfg.code_dim), jnp.float32)
    t0 = time.perf_counter()
    params = jax.jit(lambda k: policy.init(k, obs, tf_in)["params"])(jax.random.PRNGKey(0))
    jax.block_until_ready(params)
    n = sum(x.size for x in jax.tree.leaves(params))
    log(f"  init {n / 1e9:.3f}B params in {time.perf_counter() - t0:.1f}s")
    return policy, params, n


def latency(
    setting: str,
    quick: bool,
    repeats: int,
    unroll: int = 1,
    attention: str = "einsum",
    batches=(),
    params=None,
    parts=PARTS,
    trace_dir=None,
    split: bool = False,
    auto_layout: bool = False,
) -> tuple[dict, dict]:
    """Batch-1 latency by part with layer loops unrolled `unroll` layers per iteration and the Gemma attention
    `attention`; with `batches`, also the end-to-end time (and observations/s) at those batch sizes. `params`
    (bf16) are reused when given; `parts` picks what is timed besides `total` (each is compiled first); `split`:
    the end-to-end program gets per-layer weights (`models/layer_stack.py`, what `Policy` does without loops).
    `auto_layout`: the end-to-end program is compiled with XLA choosing the weights' memory layouts
    (`Layout.AUTO`) and the weights are laid out so once, before timing (a weight whose layout the matmul does
    not want is otherwise copied, or multiplied transposed, in every call); only `total` at batch 1 is timed then."""
    cfg = policy_config(setting, quick, unroll=unroll, attention=attention)
    if params is None:
        _, params, _ = init_params(cfg, setting)
        params = jax.tree.map(lambda x: x.astype(jnp.bfloat16), params)  # openpi's serving dtype
    policy = Mint4BPolicy(cfg)
    n = sum(x.size for x in jax.tree.leaves(params))
    sdat = SDAT(SDATConfig())
    tok = jax.jit(sdat.init)(jax.random.PRNGKey(1), jnp.zeros((1, 16, 7)))["params"]
    full = {"policy": layer_stack.split(params) if split else params, "tokenizer": tok}
    obs = [observation(cfg, setting, 1, s) for s in range(3)]
    pg = paligemma_config(cfg)
    pgm = PaliGemma(pg, jnp.bfloat16, cfg.remat, cfg.layer_unroll, cfg.attention)
    pgp = {"params": params["PaliGemma"]}

    def unit(o, c):
        return jnp.asarray(o["images"][c], jnp.float32) / 127.5 - 1.0

    # the production path: every camera slot in one batched SigLIP call (`PaliGemma.embed_prefix`); and the
    # earlier one call per camera, for the comparison
    vision = jax.jit(
        lambda p, o: pgm.apply(
            p, jnp.concatenate([unit(o, c) for c in cfg.context.cameras]), method=PaliGemma.embed_images
        )
    )
    vision_per_cam = jax.jit(
        lambda p, o: [pgm.apply(p, unit(o, c), method=PaliGemma.embed_images) for c in cfg.context.cameras]
    )
    prefix = jax.jit(lambda p, o: decode.prefill_context(policy, p, o))
    ctx0 = jax.jit(lambda p, o: policy.apply({"params": p}, o, method=Mint4BPolicy.encode_context))(params, obs[0])
    llm_prefix = jax.jit(
        lambda p, x, v: pgm.apply(p, [x, None], prefix_positions(v), prefix_attention(v), method=PaliGemma.llm_call)[1]
    )
    total = jax.jit(
        lambda p, o: decode.generate(policy, sdat, p, o, jax.random.PRNGKey(0), sampling=decode.GREEDY)["actions"]
    )
    res = {
        "setting": setting,
        "layer_unroll": unroll,
        "attention": attention,
        "split_layers": split,
        "params": n,
        "prefix_tokens": int(ctx0[1].shape[1]),
        "compile_s": {},
        "ms": {},
    }
    if auto_layout:
        from jax.experimental.layout import Format, Layout

        t0 = time.perf_counter()
        total = jax.jit(total, in_shardings=(Format(Layout.AUTO), None)).lower(full, obs[0]).compile()
        res["compile_s"]["total"] = time.perf_counter() - t0
        full = jax.device_put(full, total.input_formats[0][0])  # the weights once in the layouts XLA chose
        parts, batches = (), ()  # the part programs take default layouts; `total` is compiled for batch 1
    else:
        res["compile_s"]["total"] = compile_s(total, full, obs[0])
    res["auto_layout"] = auto_layout
    res["ms"]["total"] = 1e3 * timed(total, [(full, o) for o in obs], repeats)
    tag = f"[{setting} unroll {unroll} {attention}{' split' if split else ''}{' auto-layout' if auto_layout else ''}]"
    log(f"  {tag} total {res['ms']['total']:.2f} ms (compile {res['compile_s']['total']:.0f}s)")
    if trace_dir:
        name = (
            f"latency_{setting}_unroll{unroll}_{attention}"
            + ("_split" if split else "")
            + ("_auto" if auto_layout else "")
        )
        res["trace"] = traced(trace_dir, name, total, (full, obs[0]))
    for b in batches:  # throughput: one end-to-end call on a batch of observations
        obs_b = [observation(cfg, setting, b, 10 + s) for s in range(2)]
        ms = 1e3 * timed(total, [(full, o) for o in obs_b], max(5, repeats // 2))
        res.setdefault("batch", {})[str(b)] = {"ms": ms, "observations_per_s": b / ms * 1e3}
        log(f"  {tag} batch {b}: {ms:.2f} ms, {b / ms * 1e3:.0f} observations/s")
    if "vision" in parts:
        res["ms"]["vision"] = 1e3 * timed(vision, [(pgp, o) for o in obs], repeats)
    if "vision_per_camera" in parts:
        res["ms"]["vision_per_camera"] = 1e3 * timed(vision_per_cam, [(pgp, o) for o in obs], repeats)
    if auto_layout:
        log(f"  {tag} total {res['ms']['total']:.2f} ms")
        return res, params
    res["ms"]["prefix"] = 1e3 * timed(prefix, [(full, o) for o in obs], repeats)  # always: the prefix's TFLOP/s
    if "llm_prefix" in parts:
        res["ms"]["llm_prefix"] = 1e3 * timed(llm_prefix, [(pgp, ctx0[0], ctx0[1])], repeats)
    if "scales" in parts:
        valid, cond, cache = prefix(full, obs[0])
        x = policy.apply({"params": params}, cond, method=Mint4BPolicy.start_inputs)
        scale = jax.jit(
            lambda p, k, xk, v, c, cache: policy.apply(
                {"params": p}, k, xk, v, c, cache, method=Mint4BPolicy.decode_scale
            ),
            static_argnums=1,
        )
        for k in range(cfg.num_scales):
            xk = policy.apply(
                {"params": params},
                k,
                x if k == 0 else jnp.zeros((1, cfg.scales[k], x.shape[-1]), x.dtype),
                method=Mint4BPolicy.embed_scale,
            )
            step = jax.jit(lambda p, xk, v, c, cache, k=k: jnp.argmax(scale(p, k, xk, v, c, cache)[0], -1))
            res["ms"][f"scale_{k + 1}"] = 1e3 * timed(step, [(params, xk, valid, cond, cache)], repeats)
            cache = scale(params, k, xk, valid, cond, cache)[2]
    log(f"  {tag} " + " ".join(f"{k} {v:.2f}" for k, v in res["ms"].items()))
    prefix_flops = fl.siglip_forward_flops(pg.siglip, len(cfg.context.cameras)) + fl.gemma_forward_flops(
        pg.experts[:1], (res["prefix_tokens"],)
    )
    res["prefix_tflops"] = prefix_flops / 1e12
    res["prefix_tflop_per_s"] = prefix_flops / (res["ms"]["prefix"] / 1e3) / 1e12
    return res, params


def _nbytes(tree) -> int:
    return int(sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree)))


def memory_table(compiled, state) -> dict:
    """GiB of the compiled step's buffers: the parameters and the optimizer state (its arguments, donated), the
    temporaries (activations kept for the backward pass, gradients, workspace) and the outputs not aliased."""
    ma = compiled.memory_analysis()
    gib = 2.0**-30
    if ma is None:
        return {}
    return {
        "params_gib": _nbytes(state["params"]) * gib,
        "optimizer_gib": _nbytes(state["opt_state"]) * gib,
        "arguments_gib": ma.argument_size_in_bytes * gib,
        "temporaries_gib": ma.temp_size_in_bytes * gib,
        "outputs_not_aliased_gib": (ma.output_size_in_bytes - ma.alias_size_in_bytes) * gib,
    }


def train(
    setting: str,
    quick: bool,
    batches,
    repeats: int,
    budget_s: float,
    remat: str,
    out: list,
    dump,
    unroll: int = 1,
    trace_dir=None,
    attention: str = "einsum",
) -> None:
    """Appends one record per batch to `out` (and calls `dump` after each, so a run cut off keeps what it measured).
    Each record has the compiled step's memory table (`memory_table`), also for a batch that does not fit."""
    from mint_jax.train.common import struct_of
    from mint_jax.train.config import OptimConfig
    from mint_jax.train.policy import _optimizer, train_step_fn

    cfg = policy_config(setting, quick, remat=remat, unroll=unroll, attention=attention)
    pg = paligemma_config(cfg)
    policy, params, n = init_params(cfg, setting)
    scfg = SDATConfig()
    tok = jax.jit(SDAT(scfg).init)(jax.random.PRNGKey(1), jnp.zeros((1, 16, 7)))["params"]
    optim = OptimConfig(
        lr=2.5e-4,
        b1=0.9,
        b2=0.95,
        weight_decay=0.01,
        grad_clip=1.0,
        schedule="warmup_cosine",
        warmup_steps=1000,
        final_lr_factor=0.01,
        model_ema=0.0,
    )
    struct = struct_of(params)
    tx = _optimizer(optim, struct)
    state = {
        "step": jnp.zeros((), jnp.int32),
        "params": params,
        "opt_state": jax.jit(tx.init)(params),
        "rng": jax.random.PRNGKey(0),
    }
    step = jax.jit(train_step_fn(cfg, scfg, optim, struct, False), donate_argnums=(0,))
    t_start = time.perf_counter()
    n_cam, n_tok, _ = SETTINGS[setting]
    for b in batches:
        if time.perf_counter() - t_start > budget_s:
            log(f"  train: time budget spent before batch {b}")
            break
        obs = observation(cfg, setting, b, 0)
        actions = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (b, 16, 7)), jnp.float32)
        tag = {"batch": b, "remat": remat, "layer_unroll": unroll, "attention": attention}
        table = {}
        try:
            t0 = time.perf_counter()
            compiled = step.lower(state, tok, obs, actions, np.int32(30_000)).compile()
            compile_s = time.perf_counter() - t0
            table = memory_table(compiled, state)
            log(
                f"  train [{remat}, unroll {unroll}, {attention}] batch {b}: compiled in {compile_s:.0f} s, "
                f"memory (GiB) {table}"
            )
            t0 = time.perf_counter()
            state, m = compiled(state, tok, obs, actions, np.int32(30_000))
            jax.block_until_ready(m)
            first = time.perf_counter() - t0
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                state, m = compiled(state, tok, obs, actions, np.int32(30_000))
                jax.block_until_ready(m)
                ts.append(time.perf_counter() - t0)
        except Exception as e:  # XlaRuntimeError RESOURCE_EXHAUSTED: the batch does not fit
            log(f"  train batch {b}: {type(e).__name__}: {str(e)[:200]}")
            out.append({**tag, "fits": False, "memory": table, "error": str(e)[:300]})
            dump()
            break
        t = statistics.median(ts)
        f = fl.train_step_flops(fl.mint4b_forward_flops(pg, n_cam, n_tok, cfg.num_action_tokens, 512, 32, b))
        mem = jax.local_devices()[0].memory_stats() or {}
        rec = {
            **tag,
            "fits": True,
            "step_s": t,
            "compile_s": compile_s,
            "first_call_s": first,
            "memory": table,
            "samples_per_s": b / t,
            "tokens_per_s": b * (n_cam * 256 + n_tok + cfg.num_action_tokens) / t,
            "model_tflops": f / 1e12,
            "mfu_datasheet": fl.mfu(f, t),
            "peak_bytes": mem.get("peak_bytes_in_use"),
            "loss": float(m["total"]),
        }
        if trace_dir:
            holder = {"state": state}

            def one(h=holder, obs=obs, actions=actions, compiled=compiled):
                h["state"], mm = compiled(h["state"], tok, obs, actions, np.int32(30_000))
                return mm

            rec["trace"] = traced(trace_dir, f"train_{remat}_unroll{unroll}_b{b}", one, (), calls=3)
            state = holder["state"]
        log(
            f"  train [{remat}, {attention}] batch {b}: {t * 1e3:.1f} ms/step, {rec['samples_per_s']:.1f} samples/s, "
            f"MFU {rec['mfu_datasheet']:.3f}, peak {(rec['peak_bytes'] or 0) / 2**30:.1f} GiB"
        )
        out.append(rec)
        dump()


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--what", default="latency,train")
    ap.add_argument("--settings", default="a,b")
    ap.add_argument("--train-setting", default="b")
    ap.add_argument("--train-batches", default="8,16,32")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument(
        "--layer-unroll",
        default="1",
        help="comma-separated PolicyConfig.layer_unroll values (1: layer loops; 27: no loop in SigLIP or Gemma)",
    )
    ap.add_argument(
        "--attention", default="einsum", help="comma-separated PolicyConfig.attention values (einsum, xla, cudnn)"
    )
    ap.add_argument(
        "--split-layers",
        default="0",
        help="comma-separated 0/1: the end-to-end program with stacked (0) or per-layer (1) weights "
        "(models/layer_stack.py; Policy splits them when no layer loop is left)",
    )
    ap.add_argument(
        "--auto-layout",
        default="0",
        help="comma-separated 0/1: the end-to-end program with the weights in default layouts (0) or in the layouts "
        "XLA picks (1, `Layout.AUTO`, laid out once before timing; only `total` is timed)",
    )
    ap.add_argument("--parts", default=",".join(PARTS), help=f"latency parts besides total and prefix: {PARTS}")
    ap.add_argument("--latency-batches", default="", help="also time end to end at these batch sizes, e.g. 8,32")
    ap.add_argument("--train-budget-s", type=float, default=400.0, help="per remat policy")
    ap.add_argument(
        "--train-remat",
        default="nothing_saveable",
        help="comma-separated remat policies of Gemma and SigLIP to measure (models/remat.py REMAT_POLICIES)",
    )
    ap.add_argument(
        "--train-attention",
        default="einsum",
        help="comma-separated PolicyConfig.attention values of the train step (einsum; cudnn: cuDNN's fused kernel)",
    )
    ap.add_argument(
        "--train-unroll", default="1", help="comma-separated layer_unroll values of the train step (1: layer loops)"
    )
    ap.add_argument("--quick", action="store_true")
    ap.add_argument(
        "--trace",
        default=None,
        help="also trace 5 end-to-end calls (latency) / 3 steps (train) into this folder and summarise them "
        "(benchmarks/trace_summary.py: device busy and idle time, kernels by kind, the top kernels)",
    )
    ap.add_argument(
        "--out", default=None, help="also write the JSON here after every section (partial results survive a kill)"
    )
    args = ap.parse_args()
    what = args.what.split(",")
    res = {
        "benchmark": "mint4b",
        "device": str(jax.devices()[0].device_kind),
        "backend": jax.default_backend(),
        "jax": jax.__version__,
        "python": platform.python_version(),
        "quick": args.quick,
    }

    def dump():
        for r in res.get("train", []):
            if r.get("fits"):
                r["mfu_measured_peak"] = r["model_tflops"] / r["step_s"] / res["matmul_bf16_tflop_per_s"]
        if args.out:
            pathlib.Path(args.out).write_text(json.dumps(res) + "\n")

    res["matmul_bf16_tflop_per_s"] = matmul_peak(args.quick) / 1e12
    log(f"bf16 matmul: {res['matmul_bf16_tflop_per_s']:.0f} TFLOP/s")
    if "latency" in what:
        res["latency"] = {}
        batches = [int(b) for b in args.latency_batches.split(",") if b]
        parts = [p for p in args.parts.split(",") if p]
        unknown = sorted(set(parts) - set(PARTS))
        if unknown:
            ap.error(f"--parts {unknown} unknown; known: {PARTS}")
        for s in args.settings.split(","):
            params = None
            for u in [int(u) for u in args.layer_unroll.split(",")]:
                variants = [
                    (a, sp, al)
                    for a in args.attention.split(",")
                    for sp in args.split_layers.split(",")
                    for al in args.auto_layout.split(",")
                ]
                for a, sp, al in variants:
                    key = s if (u, a) == (1, "einsum") else f"{s}_unroll{u}_{a}"
                    key += ("_split" if sp == "1" else "") + ("_auto" if al == "1" else "")
                    try:
                        r, params = latency(
                            s,
                            args.quick,
                            5 if args.quick else args.repeats,
                            u,
                            a,
                            batches,
                            params,
                            parts,
                            args.trace,
                            sp == "1",
                            al == "1",
                        )
                    except Exception as e:  # e.g. cuDNN refusing a shape: the other variants still run
                        log(f"  [{key}] failed: {type(e).__name__}: {str(e)[:300]}")
                        res["latency"][key] = {"error": f"{type(e).__name__}: {str(e)[:300]}"}
                        continue
                    if "prefix_tflop_per_s" in r:  # not with auto layouts (only `total` is timed)
                        r["prefix_mfu_measured_peak"] = r["prefix_tflop_per_s"] / res["matmul_bf16_tflop_per_s"]
                    res["latency"][key] = r
                    dump()
    if "train" in what:
        batches = [int(b) for b in args.train_batches.split(",")]
        res["train"] = []
        combos = [
            (u, r, a)
            for u in [int(u) for u in args.train_unroll.split(",")]
            for r in args.train_remat.split(",")
            for a in args.train_attention.split(",")
        ]
        for unroll, remat, attention in combos:
            train(
                args.train_setting,
                args.quick,
                batches,
                2 if args.quick else 5,
                args.train_budget_s,
                remat,
                res["train"],
                dump,
                unroll,
                args.trace,
                attention,
            )
    dump()
    print(json.dumps(res))


if __name__ == "__main__":
    main()
