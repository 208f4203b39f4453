"""SDAT tokenizer throughput: encode, decode and round-trip chunks per second on one device.

What it measures
    The released / LIBERO tokenizer (`SDATConfig()` defaults: H=16 7-D actions, ch 48 x (2, 4, 8),
    codebook 512 x 32, scales (1, 2, 4)) with randomly initialised parameters (speed does not depend
    on the weights), for each compute dtype (`SDAT(cfg, dtype=...)`: fp32, or bf16 encoder/decoder
    convs with fp32 parameters; the quantizer and its nearest-code search stay fp32) and batch size:

        encode      actions (B, 16, 7) -> token indices [(B, 1), (B, 2), (B, 4)] int32
        decode      token indices -> actions (B, 16, 7), grippers as their values (-1 / +1)
        roundtrip   encode then decode, one jitted program

    Throughput is chunks (one chunk = one (16, 7) action sequence) per second. fp32 runs at XLA's
    default matmul precision (`jax_default_matmul_precision`, reported; on NVIDIA GPUs XLA's default
    lets fp32 products use TF32 tensor cores), except the nearest-code search, which asks for
    HIGHEST.

    FLOPs per chunk are read from XLA: `compiled.cost_analysis()['flops']` of the very program
    that is timed, divided by the batch. On a GPU that count leaves out the cuDNN convolutions, so
    there (`--cpu-flops auto`) each program is also compiled for the CPU on 64 chunks and that count
    is reported (the backend's own stays in `backend_flops_per_chunk`). They are what that program
    executes (e.g. a multiply by an inserted zero counts, a reassociated product counts at its own cost),
    not an independent model count; achieved TFLOP/s = those FLOPs / measured time.

Measurement
    Each (mode, dtype, batch) is lowered and compiled once (`jax.jit(...).lower(...).compile()`,
    compile time reported, never timed), run `--warmup` times, then timed `--repeats` times; one
    timed repeat dispatches N calls back to back (N chosen so a repeat lasts about `--min-time` s;
    inputs rotate among 3 distinct random sets so that no call reuses its predecessor's buffers)
    and waits with `jax.block_until_ready`. The reported time per call is the median over repeats
    of elapsed / N. At batch 1 this is dispatch-bound pipelined throughput, not single-call latency.

    `--impls` times each of several layer implementations (`mint_jax.tokenizer.layers.LayerImpl`, e.g.
    'default;conv=shift;conv=shift,norm=onepass,attn=reduce'; the same parameters, the same function; 'default'
    is the original paths, 'auto' (the default) what `SDAT` picks on this backend) and
    compares each one's round trip at the largest batch (and its token indices, where encode was timed) with
    the first one's on the same inputs.

    Optional: `--breakdown` times the pieces of the round trip separately at the largest batch
    (actions -> latent f, f -> indices, indices -> f_hat, f_hat -> actions); `--profile DIR` traces
    a few round-trip calls at the largest batch with `jax.profiler` and reports the device kernels
    that take the most time (needs a GPU trace; the top kernels and the time by kind of kernel go into the
    JSON). `--out FILE` rewrites the JSON there after every case, so a run cut off keeps what it measured.

    Progress goes to stderr; stdout gets exactly one JSON line. Imports nothing from
    `mint_jax.data` (no TensorFlow).

Run
    python benchmarks/tokenizer_throughput.py                      # 1, 1024, 65536; fp32 + bf16
    python benchmarks/tokenizer_throughput.py --quick              # CPU smoke run (small batches)
    python benchmarks/tokenizer_throughput.py --batches 65536 --dtypes bf16 --modes roundtrip
    python benchmarks/tokenizer_throughput.py --breakdown --profile /tmp/prof
    python benchmarks/tokenizer_throughput.py --batches 65536 --modes roundtrip --impls 'default;conv=shift'
"""

from __future__ import annotations

import argparse
import collections
import glob
import importlib.metadata
import json
import math
import os
import pathlib
import platform
import statistics
import sys
import time

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

import flax  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from mint_jax.tokenizer.api import raw_to_actions  # noqa: E402
from mint_jax.tokenizer.config import SDATConfig  # noqa: E402
from mint_jax.tokenizer.layers import LayerImpl  # noqa: E402
from mint_jax.tokenizer.model import SDAT  # noqa: E402

DTYPES = {"fp32": jnp.float32, "bf16": jnp.bfloat16}
MODES = ("encode", "decode", "roundtrip")
N_INPUT_SETS = 3


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def random_actions(cfg: SDATConfig, batch: int, seed: int) -> np.ndarray:
    """Plausible normalised actions: smooth continuous dims in [-1, 1], grippers -1 / +1."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, cfg.horizon)[None, :, None]
    freq = rng.uniform(0.5, 2.0, (batch, 1, cfg.action_dim))
    phase = rng.uniform(0.0, 2 * np.pi, (batch, 1, cfg.action_dim))
    a = 0.6 * np.sin(2 * np.pi * freq * t + phase) + 0.1 * rng.normal(size=(batch, cfg.horizon, cfg.action_dim))
    a = np.clip(a, -1.0, 1.0)
    g = list(cfg.layout.grippers)
    a[..., g] = np.where(rng.random((batch, 1, len(g))) < 0.5, -1.0, 1.0)
    return a.astype(np.float32)


class Programs:
    """The jittable functions of one (config, dtype): params first, then the batch."""

    def __init__(self, cfg: SDATConfig, dtype, impl: LayerImpl | None = None):
        self.cfg, self.model = cfg, SDAT(cfg, dtype=dtype, impl=impl)

    def apply(self, params, *args, method):
        return self.model.apply({"params": params}, *args, method=method)

    def encode(self, params, actions):
        return self.apply(params, actions, method=SDAT.encode)

    def decode(self, params, idx):
        return raw_to_actions(self.cfg, self.apply(params, idx, method=SDAT.decode_indices))

    def roundtrip(self, params, actions):
        return self.decode(params, self.encode(params, actions))

    # pieces of the round trip (--breakdown)
    def latent(self, params, actions):
        return self.apply(params, actions, method=SDAT.latent)

    def quantize(self, params, f):
        return self.apply(params, f, method=lambda m, f: m.quantizer(f)["idx"])

    def dequantize(self, params, idx):
        return self.apply(params, idx, method=lambda m, i: m.quantizer.indices_to_fhat(i)[-1])

    def decode_latent(self, params, fhat):
        return raw_to_actions(self.cfg, self.apply(params, fhat, method=SDAT.decode_latent))


def compiled_flops(compiled) -> float | None:
    cost = compiled.cost_analysis()
    if isinstance(cost, (list, tuple)):  # older jax: one dict per device program
        cost = cost[0] if cost else None
    return float(cost["flops"]) if cost and "flops" in cost else None


def cpu_flops_per_chunk(fn, params, x, batch: int, n: int = 64) -> float | None:
    """FLOPs per chunk of fn compiled for the CPU on the first min(batch, n) chunks. On GPU, XLA's
    cost analysis leaves out cuDNN convolution custom calls (measured on an H100: 1.6 MFLOP per
    round-trip chunk instead of ~105), so GPU runs report this complete count instead."""
    cpu = jax.devices("cpu")[0]
    n = min(batch, n)
    xs = jax.tree.map(lambda a: jax.device_put(np.asarray(a)[:n], cpu), x)
    with jax.default_device(cpu):
        compiled = jax.jit(fn).lower(jax.device_put(params, cpu), xs).compile()
    f = compiled_flops(compiled)
    return f / n if f else None


def time_program(
    fn, params, inputs, *, warmup: int, repeats: int, min_time: float, label: str, cpu_flops: bool = False
) -> dict:
    """Compile fn(params, x) for inputs[0]'s shapes, then time it; see the module docstring."""
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(params, inputs[0]).compile()
    compile_s = time.perf_counter() - t0
    flops = compiled_flops(compiled)
    backend_flops = flops
    if cpu_flops:
        b = jax.tree.leaves(inputs[0])[0].shape[0]
        fpc = cpu_flops_per_chunk(fn, params, inputs[0], b)
        flops = fpc * b if fpc else None
    for i in range(warmup):
        jax.block_until_ready(compiled(params, inputs[i % len(inputs)]))
    t0 = time.perf_counter()
    jax.block_until_ready(compiled(params, inputs[0]))
    one = time.perf_counter() - t0
    n = max(1, min(10_000, math.ceil(min_time / max(one, 1e-6))))
    runs = []
    for _ in range(repeats):
        out = None
        t0 = time.perf_counter()
        for i in range(n):
            out = compiled(params, inputs[i % len(inputs)])
        jax.block_until_ready(out)
        runs.append((time.perf_counter() - t0) / n)
    sec = statistics.median(runs)
    log(
        f"[{label}] {sec * 1e3:9.4f} ms/call  (compile {compile_s:5.1f}s, {n} calls x {repeats} repeats, "
        f"spread {min(runs) * 1e3:.4f}-{max(runs) * 1e3:.4f} ms)"
    )
    return {
        "sec": sec,
        "runs_ms": [round(r * 1e3, 5) for r in runs],
        "calls_per_repeat": n,
        "compile_s": round(compile_s, 2),
        "flops": flops,
        "backend_flops": backend_flops,
        "compiled": compiled,
    }


def kernel_kind(name: str, op: str) -> str:
    """A device kernel's kind, from its name and HLO op: conv (cuDNN), gemm (cuBLAS / cuBLASLt / Triton dot
    fusions), reduce (reduction fusions), elementwise (loop fusions), copy (transposes, copies), other."""
    n, o = name.lower(), op.lower()
    if any(k in n for k in ("xmma", "cudnn", "implicit_convolve", "conv")) or "conv" in o:
        return "conv"
    if any(k in n for k in ("gemm", "cublas", "cutlass", "sm90_", "sm80_", "dot")) or any(
        k in o for k in ("gemm", "dot", "cublas")
    ):
        return "gemm"
    if "reduce" in n or "reduction" in n or "reduce" in o:
        return "reduce"
    if "copy" in n or "transpose" in n or "copy" in o or "transpose" in o:
        return "copy"
    if "fusion" in n or "loop" in n or "fusion" in o:
        return "elementwise"
    return "other"


def profile_kernels(fn, params, inputs, trace_dir: str, calls: int = 5, top: int = 25) -> dict:
    """Trace `calls` calls of compiled fn; sum device-kernel time by kernel name (per call)."""
    from jax.profiler import ProfileData

    for x in inputs:
        jax.block_until_ready(fn(params, x))
    jax.profiler.start_trace(trace_dir)
    for i in range(calls):
        jax.block_until_ready(fn(params, inputs[i % len(inputs)]))
    jax.profiler.stop_trace()
    files = sorted(
        glob.glob(f"{trace_dir}/**/*.xplane.pb", recursive=True), key=lambda p: pathlib.Path(p).stat().st_mtime
    )
    if not files:
        return {"error": "no xplane.pb written"}
    data = ProfileData.from_file(files[-1])
    by_name, by_op, n_kernels = collections.Counter(), collections.Counter(), collections.Counter()
    by_kind, n_kind = collections.Counter(), collections.Counter()
    lines = {}
    for plane in data.planes:
        if plane.name.startswith("/device:"):
            lines.update({f"{plane.name} | {line.name}": line for line in plane.lines})
    # kernels are on the per-stream lines; other lines (modules, ops) summarise the same time
    kernel_lines = [k for k in lines if "stream" in k.split(" | ")[1].lower()]
    for key in kernel_lines:
        for ev in lines[key].events:
            stats = dict(ev.stats)
            by_name[ev.name] += ev.duration_ns
            n_kernels[ev.name] += 1
            op = str(stats.get("hlo_op") or ev.name)
            by_op[op] += ev.duration_ns
            kind = kernel_kind(ev.name, op)
            by_kind[kind] += ev.duration_ns
            n_kind[kind] += 1
    total = sum(by_name.values())
    if not total:
        return {"error": "no device kernel events found", "lines": sorted(lines)[:40]}
    return {
        "calls": calls,
        "device_kernel_us_per_call": round(total / calls / 1e3, 2),
        "kernels_per_call": round(sum(n_kernels.values()) / calls, 1),
        "by_kind": {
            k: {"us_per_call": round(v / calls / 1e3, 2), "share": round(v / total, 4), "launches": n_kind[k] // calls}
            for k, v in by_kind.most_common()
        },
        "top_kernels": [
            {
                "name": k[:160],
                "us_per_call": round(v / calls / 1e3, 2),
                "share": round(v / total, 4),
                "launches_per_call": round(n_kernels[k] / calls, 1),
            }
            for k, v in by_name.most_common(top)
        ],
        "top_hlo_ops": [
            {"op": k[:160], "us_per_call": round(v / calls / 1e3, 2), "share": round(v / total, 4)}
            for k, v in by_op.most_common(top)
        ],
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="CPU smoke run: batches 1,32, fewer repeats")
    p.add_argument("--batches", default=None, help="comma-separated batch sizes (default 1,1024,65536)")
    p.add_argument("--dtypes", default="fp32,bf16", help=f"comma-separated, of {sorted(DTYPES)}")
    p.add_argument("--modes", default=",".join(MODES), help=f"comma-separated, of {list(MODES)}")
    p.add_argument("--repeats", type=int, default=None, help="timed repeats (default 7; 3 with --quick)")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--min-time", type=float, default=None, help="seconds per timed repeat (default 0.25; 0.05 quick)")
    p.add_argument("--breakdown", action="store_true", help="time the round trip's pieces at the largest batch")
    p.add_argument("--profile", default=None, metavar="DIR", help="trace the largest-batch round trip into DIR")
    p.add_argument("--detail-dtypes", default="fp32,bf16", help="dtypes that --breakdown / --profile cover")
    p.add_argument(
        "--budget-s",
        type=float,
        default=None,
        help="skip the cases still to run once this many seconds have passed (listed in 'skipped')",
    )
    p.add_argument(
        "--cpu-flops",
        choices=("auto", "on", "off"),
        default="auto",
        help="count FLOPs on a CPU compile of each program (auto: when the device is not a CPU)",
    )
    p.add_argument(
        "--impls",
        default="auto",
        help="';'-separated LayerImpl specs, e.g. 'default;conv=shift,norm=onepass' (the first is the reference; "
        "'default' = the original paths, 'auto' = what SDAT uses on this backend)",
    )
    p.add_argument("--out", default=None, metavar="FILE", help="also write the JSON here, after every case")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    impls = [LayerImpl.parse(x) for x in args.impls.split(";")]

    batches = [int(b) for b in (args.batches or ("1,32" if args.quick else "1,1024,65536")).split(",")]
    dtypes = args.dtypes.split(",")
    modes = args.modes.split(",")
    for d in dtypes:
        if d not in DTYPES:
            p.error(f"unknown dtype {d!r}")
    for m in modes:
        if m not in MODES:
            p.error(f"unknown mode {m!r}")
    repeats = args.repeats or (3 if args.quick else 7)
    min_time = args.min_time or (0.05 if args.quick else 0.25)

    t_start = time.perf_counter()
    cfg = SDATConfig()
    dev = jax.devices()[0]
    cpu_count = args.cpu_flops == "on" or (args.cpu_flops == "auto" and dev.platform != "cpu")
    log(f"[setup] {dev.platform} {dev.device_kind}; jax {jax.__version__}; batches {batches}; dtypes {dtypes}")
    init_a = jnp.asarray(random_actions(cfg, 2, args.seed))
    params = jax.jit(lambda r, a: SDAT(cfg).init(r, a)["params"])(jax.random.PRNGKey(args.seed), init_a)
    n_params = sum(x.size for x in jax.tree_util.tree_leaves(params))
    actions = {
        b: [jax.device_put(random_actions(cfg, b, args.seed + 1 + i)) for i in range(N_INPUT_SETS)] for b in batches
    }

    results, skipped, encoders, extras, roundtrips = [], [], {}, {}, {}
    big = max(batches)

    def out_of_time(what: str) -> bool:
        if args.budget_s and time.perf_counter() - t_start > args.budget_s:
            skipped.append(what)
            log(f"[budget] skipping {what}")
            return True
        return False

    def pick(mode, dtype, batch, impl):
        return next(
            (
                r["chunks_per_s"]
                for r in results
                if (r["mode"], r["dtype"], r["batch"], r["impl"]) == (mode, dtype, batch, impl)
            ),
            None,
        )

    def report() -> dict:
        return {
            "benchmark": "tokenizer_throughput",
            "device": dev.device_kind,
            "platform": dev.platform,
            "device_count": jax.device_count(),
            "jax_version": jax.__version__,
            "jaxlib_version": importlib.metadata.version("jaxlib"),
            "flax_version": flax.__version__,
            "python": platform.python_version(),
            "default_matmul_precision": jax.config.jax_default_matmul_precision,
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "config": {
                "horizon": cfg.horizon,
                "action_dim": cfg.action_dim,
                "ch": cfg.ch,
                "ch_mult": list(cfg.ch_mult),
                "codebook": [cfg.codebook_size, cfg.code_dim],
                "scales": list(cfg.scales),
                "latent_len": cfg.latent_len,
                "params": int(n_params),
                "weights": "random init",
            },
            "impls": [i.spec() for i in impls],
            "flops_source": (
                "XLA cost_analysis()['flops'] of each program compiled for the CPU on 64 chunks (the GPU "
                "count omits cuDNN convolutions; it is kept as backend_flops_per_chunk)"
            )
            if cpu_count
            else "XLA compiled.cost_analysis()['flops'] of each timed program / batch",
            "timing": {
                "repeats": repeats,
                "warmup": args.warmup,
                "min_time_s": min_time,
                "statistic": "median over repeats of (elapsed / calls) after block_until_ready",
                "input_sets": N_INPUT_SETS,
            },
            "quick": args.quick,
            "headline": {
                f"roundtrip_{d}_B{big}_chunks_per_s" + ("" if i == impls[0] else f"[{i.spec()}]"): pick(
                    "roundtrip", d, big, i.spec()
                )
                for i in impls
                for d in dtypes
            },
            "results": results,
            "skipped": skipped,
            **extras,
            "total_s": round(time.perf_counter() - t_start, 1),
        }

    def save():
        if args.out:
            pathlib.Path(args.out).write_text(json.dumps(report()) + "\n")

    for impl in impls:
        ispec = impl.spec()
        for dname in dtypes:
            progs = Programs(cfg, DTYPES[dname], impl)
            tag = dname if len(impls) == 1 else f"{dname} {ispec}"
            for b in batches:
                for mode in modes:
                    if out_of_time(f"{mode} {tag} B={b}"):
                        continue
                    if mode == "decode":  # fed the real token indices of the actions (encoded untimed)
                        enc = encoders.get((ispec, dname, b)) or jax.jit(progs.encode)
                        inputs = [enc(params, a) for a in actions[b]]
                    else:
                        inputs = actions[b]
                    r = time_program(
                        getattr(progs, mode),
                        params,
                        inputs,
                        warmup=args.warmup,
                        repeats=repeats,
                        min_time=min_time,
                        label=f"{mode:9s} {tag} B={b}",
                        cpu_flops=cpu_count,
                    )
                    if mode == "encode":
                        encoders[ispec, dname, b] = r["compiled"]
                    if mode == "roundtrip" and b == big:
                        roundtrips[ispec, dname] = r["compiled"]
                    fpc = r["flops"] / b if r["flops"] else None
                    results.append(
                        {
                            "mode": mode,
                            "dtype": dname,
                            "batch": b,
                            "impl": ispec,
                            "chunks_per_s": round(b / r["sec"], 1),
                            "ms_per_call": round(r["sec"] * 1e3, 5),
                            "runs_ms": r["runs_ms"],
                            "calls_per_repeat": r["calls_per_repeat"],
                            "flops_per_chunk": round(fpc) if fpc else None,
                            "backend_flops_per_chunk": round(r["backend_flops"] / b) if r["backend_flops"] else None,
                            "tflops": round(r["flops"] / r["sec"] / 1e12, 2) if r["flops"] else None,
                            "compile_s": r["compile_s"],
                        }
                    )
                    save()

            if dname not in args.detail_dtypes.split(","):
                continue
            key = f"{dname}_B{big}" if len(impls) == 1 else f"{ispec}|{dname}_B{big}"
            if args.breakdown and not out_of_time(f"breakdown {tag}"):
                # each piece is fed what the previous piece computed from the same actions
                pieces, inputs = {}, actions[big]
                for name in ("latent", "quantize", "dequantize", "decode_latent"):
                    r = time_program(
                        getattr(progs, name),
                        params,
                        inputs,
                        warmup=args.warmup,
                        repeats=repeats,
                        min_time=min_time,
                        label=f"{name:13s} {tag} B={big}",
                        cpu_flops=cpu_count,
                    )
                    pieces[name] = {
                        "ms_per_call": round(r["sec"] * 1e3, 5),
                        "flops_per_chunk": round(r["flops"] / big) if r["flops"] else None,
                        "tflops": round(r["flops"] / r["sec"] / 1e12, 2) if r["flops"] else None,
                    }
                    inputs = [r["compiled"](params, x) for x in inputs]
                extras.setdefault("breakdown", {})[key] = pieces
                save()
            if args.profile and not out_of_time(f"profile {tag}"):
                fn = roundtrips.get((ispec, dname)) or jax.jit(progs.roundtrip)
                trace_dir = f"{args.profile}/{len(extras.get('profile', {}))}_{dname}_B{big}"
                prof = profile_kernels(fn, params, actions[big], trace_dir)
                prof["impl"] = ispec
                extras.setdefault("profile", {})[f"roundtrip_{key}"] = prof
                for k, v in prof.get("by_kind", {}).items():
                    log(f"[profile {tag}] {k:12s} {v['us_per_call']:9.2f} us {v['share']:6.1%} x{v['launches']}")
                for k in prof.get("top_kernels", [])[:12]:
                    log(
                        f"[profile {tag}] {k['us_per_call']:9.2f} us {k['share']:6.1%} "
                        f"x{k['launches_per_call']:<5} {k['name'][:100]}"
                    )
                save()

    # bf16 vs fp32 agreement of the token indices (same params, same actions, same impl)
    b = min((x for x in batches if x >= 64), default=big)
    i0 = impls[0].spec()
    if (i0, "fp32", b) in encoders and (i0, "bf16", b) in encoders:
        x0 = actions[b][0]
        i32, i16 = encoders[i0, "fp32", b](params, x0), encoders[i0, "bf16", b](params, x0)
        extras["bf16_vs_fp32_index_agreement"] = {
            f"scale_{k + 1}": round(float(np.mean(np.asarray(x) == np.asarray(y))), 4)
            for k, (x, y) in enumerate(zip(i32, i16))
        } | {"batch": b, "impl": i0}

    # every impl against the first: token indices (where encode was timed) and round-trip actions
    for impl in impls[1:]:
        ispec, agree = impl.spec(), {}
        for dname in dtypes:
            enc0, enc1 = encoders.get((i0, dname, b)), encoders.get((ispec, dname, b))
            if enc0 and enc1:
                x0 = actions[b][0]
                agree[f"{dname}_index_agreement_B{b}"] = [
                    round(float(np.mean(np.asarray(x) == np.asarray(y))), 5)
                    for x, y in zip(enc0(params, x0), enc1(params, x0))
                ]
            rt0, rt1 = roundtrips.get((i0, dname)), roundtrips.get((ispec, dname))
            if rt0 and rt1:
                y0 = np.asarray(rt0(params, actions[big][0]), np.float64)
                y1 = np.asarray(rt1(params, actions[big][0]), np.float64)
                per_chunk = np.abs(y1 - y0).max(axis=(1, 2))
                agree[f"{dname}_roundtrip_B{big}"] = {
                    "max_abs_diff": float(per_chunk.max()),
                    "median_chunk_max_abs_diff": float(np.median(per_chunk)),
                    "frac_chunks_within_1e-2": round(float(np.mean(per_chunk < 1e-2)), 5),
                }
        if agree:
            extras.setdefault("impl_vs_first", {})[ispec] = agree
    save()

    log("[summary] impl | dtype | batch | mode | ms/call | chunks/s")
    for r in results:
        log(
            f"[summary] {r['impl']} | {r['dtype']} | {r['batch']} | {r['mode']} | {r['ms_per_call']:.3f} | "
            f"{r['chunks_per_s']:,.0f}"
        )
    for k, v in extras.get("breakdown", {}).items():
        log(f"[summary] breakdown {k}: " + ", ".join(f"{n} {x['ms_per_call']:.2f} ms" for n, x in v.items()))
    for k, v in extras.get("impl_vs_first", {}).items():
        log(f"[summary] vs first {k}: {json.dumps(v)}")

    result = report()
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
