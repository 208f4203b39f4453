"""Where the quickstart's trainer stages spend their time on this machine: the input stream alone, the compiled
step alone (one batch, reused) and the two together, as `mint quickstart` runs them (prints one JSON line).

    python benchmarks/quickstart_stages.py --demos runs/quickstart/demos --tokenizer runs/quickstart/sdat \
        [--steps 200] [--what tokenizer,policy] [--policy-set policy.layer_unroll=4] [--trace DIR] [--donation]

`--demos`: a `mint sim demos` dataset (the quickstart's OUT/demos); `--tokenizer`: a trained `sdat_sim`
checkpoint dir (OUT/sdat), needed for the policy. Seconds per step after `--warmup` steps (compilation).
`--donation`: instead, each trainer's step with its state donated and without (`train/common.py: donate_state`),
timed alternately in one process, with the copies XLA put in each program.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import sys
import tempfile
import time

import jax

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))


def _time(fn, n: int) -> float:
    t0 = time.perf_counter()
    for _ in range(n):
        out = fn()
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / n


def profile(trainer, steps: int, warmup: int, trace_dir: str | None = None) -> dict:
    from mint_jax.train import lifecycle

    with tempfile.TemporaryDirectory() as wd:
        stats = trainer.norm_stats(None)
        t0 = time.perf_counter()
        batches = lifecycle._data_stream(trainer, stats, pathlib.Path(wd), 0)
        first = next(batches)
        t_open = time.perf_counter() - t0
        state = trainer.init_state()
        one_step = trainer.prepare(state)
        t0 = time.perf_counter()
        for _ in range(warmup):
            state, m, _ = one_step(state, first)
        jax.block_until_ready(state)
        t_compile = time.perf_counter() - t0

        def fixed():
            nonlocal state
            state, m, _ = one_step(state, first)
            return m

        def loader():
            return next(batches)

        def both():
            nonlocal state
            state, m, _ = one_step(state, next(batches))
            return m

        res = {}
        if trace_dir:  # XLA's thunks, by name (benchmarks/trace_summary.py)
            import trace_summary

            n = min(steps, 20)
            with jax.profiler.trace(trace_dir, create_perfetto_trace=True):
                _time(fixed, n)
            events = trace_summary.load_events(trace_summary.find_trace(pathlib.Path(trace_dir)))
            res["trace"] = trace_summary.summarize(events, "/host:CPU", n, top=25)
        return res | {
            "open_and_first_batch_s": round(t_open, 2),
            "compile_and_warmup_s": round(t_compile, 2),
            "step_fixed_batch_ms": 1e3 * _time(fixed, steps),
            "loader_ms": 1e3 * _time(loader, steps),
            "step_with_loader_ms": 1e3 * _time(both, steps),
            "batch": len(first["actions"]),
        }


def donation(make_step, state, args_fn, steps: int, reps: int = 6) -> dict:
    """The jitted step with its state donated and without, timed alternately in blocks (`steps // reps` steps each)
    in this one process, so that a busy neighbour slows both alike: median ms per step and the copies in each
    compiled program."""
    import re

    import numpy as np

    fns = {"donated": make_step(True), "kept": make_step(False)}
    states, out = {}, {}
    for name, fn in fns.items():
        s0 = jax.tree.map(lambda x: x.copy(), state)
        out[f"{name}_copies"] = len(re.findall(r" copy\(", fn.lower(s0, *args_fn()).compile().as_text()))
        states[name], _ = fn(s0, *args_fn())
    times = {name: [] for name in fns}
    n = max(1, steps // reps)
    for _ in range(reps):
        for name, fn in fns.items():
            s = states[name]
            t0 = time.perf_counter()
            for _ in range(n):
                s, _ = fn(s, *args_fn())
            jax.block_until_ready(s)
            times[name].append(1e3 * (time.perf_counter() - t0) / n)
            states[name] = s
    return out | {f"{name}_step_ms": float(np.median(v)) for name, v in times.items()}


def first_batch_and_state(trainer):
    from mint_jax.train import lifecycle

    with tempfile.TemporaryDirectory() as wd:
        batches = lifecycle._data_stream(trainer, trainer.norm_stats(None), pathlib.Path(wd), 0)
        return next(batches), trainer.init_state()


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--demos", required=True)
    ap.add_argument("--tokenizer")
    ap.add_argument("--what", default="tokenizer,policy")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--tokenizer-set", action="append", default=[], help="KEY=VALUE override of sdat_sim (repeatable)")
    ap.add_argument("--policy-set", action="append", default=[], help="KEY=VALUE override of mint30m_sim (repeatable)")
    ap.add_argument("--trace", default=None, help="also trace 20 steps of each trainer into DIR/<trainer> (CPU thunks)")
    ap.add_argument(
        "--donation", action="store_true", help="instead: each step with its state donated and without, alternately"
    )
    args = ap.parse_args()
    from mint_jax.configs.policy import get_preset as policy_preset
    from mint_jax.configs.tokenizer import get_preset as tokenizer_preset
    from mint_jax.overrides import apply_strings

    out = {
        "benchmark": "quickstart_stages",
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "jax": jax.__version__,
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }
    what = args.what.split(",")
    if "tokenizer" in what:
        from mint_jax.train import tokenizer as tt

        cfg = apply_strings(tokenizer_preset("sdat_sim").with_datasets([args.demos]), args.tokenizer_set)
        trace = args.trace and os.path.join(args.trace, "tokenizer")
        run = tt._Run(cfg, progress=False)
        if args.donation:
            import numpy as np

            batch, state = first_batch_and_state(run)
            struct, total = tt._struct(state["params"]), np.int32(cfg.steps)
            out["tokenizer"] = donation(
                lambda d: tt.make_train_step(cfg.sdat, cfg.optim, struct, donate=d),
                state,
                lambda: (batch["actions"], total),
                args.steps,
            )
        else:
            out["tokenizer"] = profile(run, args.steps, args.warmup, trace)
        print(json.dumps(out["tokenizer"]), file=sys.stderr)
    if "policy" in what:
        if not args.tokenizer:
            ap.error("--what policy needs --tokenizer (a trained sdat_sim checkpoint dir)")
        from mint_jax.policy.frozen_tokenizer import load_frozen_tokenizer
        from mint_jax.train import policy as tp

        cfg = policy_preset("mint30m_sim").with_datasets([args.demos]).replace(tokenizer=args.tokenizer)
        cfg = apply_strings(cfg, args.policy_set)
        tok_params, scfg, assets = load_frozen_tokenizer(args.tokenizer, cfg.policy, cfg.data.horizon)
        stats = assets.get("norm_stats")
        cfg = cfg.replace(data=cfg.data.replace(normalization=stats["normalization"]))
        trace = args.trace and os.path.join(args.trace, "policy")
        run = tp._Run(cfg, args.tokenizer, tok_params, scfg, {}, progress=False)
        if args.donation:
            import numpy as np

            from mint_jax.train.common import struct_of

            batch, state = first_batch_and_state(run)
            struct, total = struct_of(state["params"]), np.int32(cfg.steps)
            obs = tp.observation_from_batch(cfg.policy, batch)
            out["policy"] = donation(
                lambda d: tp.make_train_step(cfg.policy, scfg, cfg.optim, struct, cfg.augment, donate=d),
                state,
                lambda: (tok_params, obs, batch["actions"], total),
                args.steps,
            )
        else:
            out["policy"] = profile(run, args.steps, args.warmup, trace)
        print(json.dumps(out["policy"]), file=sys.stderr)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
