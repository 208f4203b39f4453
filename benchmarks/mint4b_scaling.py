"""MINT-4B FSDP scaling across the devices of one host: train step time, samples/s, MFU and peak memory on
1, 2, 4 and 8 devices at the same per-device batch, the largest per-device batch that fits, and one
multi-process run (one process per device, `jax.distributed`).

What it measures
    The preset's policy (default `mint4b_bridge`: SigLIP So400m + Gemma-2B + Gemma-300M, fp32 master params,
    bf16 compute, AdamW, no EMA copy, the frozen SDAT encode inside the step) on a mesh `data=1, fsdp=n`
    (`mint_jax/sharding.py`), global batch = n x `--per-device-batch`. Each size runs in its own process, so
    that `peak_bytes_in_use` is that size's own peak and an out-of-memory batch cannot poison the next size.
    Per size: compile + first step (reported, never in the timing), then the median of `--repeats` steps.
        samples/s        global batch / step time
        mfu              model FLOPs (`train/flops.py`: 3 x forward) / step time / (n x datasheet peak)
        efficiency       samples/s(n) / (n x samples/s(1))
        max_batch        the largest of `--search-batches` (per device) whose step runs, for the sizes in
                         `--search-sizes` (each candidate is a compile: ~1 min at full size on a GPU)
    --multiprocess N: N processes on this host (`MINT_COORDINATOR_ADDRESS` on 127.0.0.1, one GPU each via
    `MINT_LOCAL_DEVICE_IDS`, NCCL with NVLink multicast off; on CPU each gets its share of fake devices),
    the same global mesh, init and batches as the one-process run of that size: step time and the largest
    relative difference of the per-step losses against it.

Run
    python benchmarks/mint4b_scaling.py                                   # every local GPU: sizes 1,2,4,8 <= n
    python benchmarks/mint4b_scaling.py --sizes 1 --search-sizes 1        # one GPU: n = 1 and its largest batch
    python benchmarks/mint4b_scaling.py --quick --devices 8 --multiprocess 2   # CPU check: mint4b_dummy
Progress on stderr; stdout gets one JSON line. Goal on 8 H100s: efficiency >= 0.9.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import socket
import statistics
import subprocess
import sys
import time

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
HERE = pathlib.Path(__file__).resolve()


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def _args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=None, help="policy preset (default mint4b_bridge; mint4b_dummy with --quick)")
    ap.add_argument("--sizes", default="1,2,4,8", help="device counts (those above the local count are skipped)")
    ap.add_argument("--per-device-batch", type=int, default=8)
    ap.add_argument("--search-batches", default="16,32,48,64", help="per-device batches tried for max_batch")
    ap.add_argument("--search-sizes", default="1", help="sizes whose largest batch is searched ('' for none)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--multiprocess", type=int, default=0, metavar="N", help="also run N processes (0: skip)")
    ap.add_argument("--remat", default=None, help="Gemma remat policy (default: the preset's)")
    ap.add_argument("--devices", type=int, default=8, help="fake CPU devices when there is no accelerator")
    ap.add_argument("--quick", action="store_true", help="mint4b_dummy (CPU check of the script)")
    ap.add_argument("--timeout-s", type=float, default=900, help="per child process")
    # internal: one measurement in this process
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    return ap.parse_args(argv)


# ----------------------------------------------------------------------------------------------- child side


def _child(args) -> dict:
    """One size (or one process of a multi-process run): JSON of the measurement."""
    spec = json.loads(args.child)
    import jax

    if spec.get("processes", 1) > 1:
        from mint_jax.train import distributed

        distributed.initialize()
    import jax.numpy as jnp
    import numpy as np

    sys.path.insert(0, str(REPO_ROOT))
    sys.path.insert(0, str(HERE.parent))
    import dataclasses

    from mint4b_sharded import batch_shardings, pieces

    from mint_jax import sharding as sh
    from mint_jax.configs.policy import get_preset
    from mint_jax.tokenizer.model import SDAT
    from mint_jax.train import flops as fl
    from mint_jax.train.common import host_to_global

    cfg = get_preset(spec["config"])
    pcfg = cfg.policy if spec["remat"] is None else dataclasses.replace(cfg.policy, remat=spec["remat"])
    n = spec["size"]
    devices = jax.devices()
    if len(devices) < n:
        raise SystemExit(f"mint4b_scaling: size {n} needs {n} devices, this job has {len(devices)}")
    if spec.get("processes", 1) > 1 and len(devices) != n:
        raise SystemExit(f"mint4b_scaling: a {spec['processes']}-process run of size {n} sees {len(devices)} devices")
    mesh = sh.make_mesh(data=1, fsdp=n, devices=devices[:n])
    kind = devices[0].device_kind
    peak = fl.device_peak(kind)
    flops_frame = fl.policy_train_flops_per_frame(pcfg)
    out = {
        "size": n,
        "processes": jax.process_count(),
        "device_kind": kind,
        "platform": devices[0].platform,
        "per_device_batch": spec["batch"],
        "runs": [],
    }
    init_fn, step, _, scfg = pieces(pcfg, cfg.optim, n * spec["batch"])
    t0 = time.perf_counter()
    # numpy inputs: the same value in every process (a process-local jax.Array could not enter a global jit)
    state, shardings = sh.init_sharded(init_fn, np.asarray(jax.random.key_data(jax.random.PRNGKey(0))), mesh=mesh)
    jax.block_until_ready(state)
    out["init_s"] = time.perf_counter() - t0
    out["params"] = int(sum(x.size for x in jax.tree.leaves(state["params"])))
    tok = jax.device_get(jax.jit(SDAT(scfg).init)(jax.random.PRNGKey(1), jnp.zeros((1, scfg.horizon, 7)))["params"])
    tok = host_to_global(tok, jax.tree.map(lambda _: sh.replicated(mesh), tok))
    log(
        f"[size {n}, process {jax.process_index()}/{jax.process_count()}] {out['params'] / 1e9:.3f}B params, "
        f"init {out['init_s']:.1f}s"
    )

    def global_batch(ab, i):
        # the same global values in every process and for every mesh: each device takes its rows
        r = np.random.default_rng(1000 + i)
        obs = jax.tree.map(
            lambda s: (
                r.integers(0, 256, s.shape)
                if s.dtype == np.uint8
                else np.ones(s.shape)
                if s.dtype == np.bool_
                else r.integers(1, 200, s.shape)
                if s.dtype == np.int32
                else r.normal(size=s.shape)
            ).astype(s.dtype),
            ab["obs"],
        )
        host = {"obs": obs, "actions": r.uniform(-1, 1, ab["actions"].shape).astype(np.float32)}
        return {"tok": tok, **host_to_global(host, jax.tree.map(lambda _: sh.batch_sharding(mesh), host))}

    for b in [spec["batch"]] + spec.get("search", []):
        _, _, ab, _ = pieces(pcfg, cfg.optim, n * b)
        fn = sh.jit_train_step(step, shardings, batch_shardings(mesh, ab), mesh)
        batches = [global_batch(ab, i) for i in range(2)]
        rec = {"per_device_batch": b, "global_batch": n * b}
        try:
            t0 = time.perf_counter()
            state, m = fn(state, batches[0])
            losses = [float(m["total"])]
            rec["first_step_s"] = time.perf_counter() - t0
            ts = []
            for i in range(spec["repeats"]):
                t0 = time.perf_counter()
                state, m = fn(state, batches[(i + 1) % 2])
                losses.append(float(m["total"]))  # the float() waits for the step
                ts.append(time.perf_counter() - t0)
        except Exception as e:  # noqa: BLE001  XlaRuntimeError RESOURCE_EXHAUSTED: this batch does not fit
            log(f"[size {n}] per-device batch {b}: {type(e).__name__}: {str(e)[:200]}")
            rec.update(fits=False, error=f"{type(e).__name__}: {str(e)[:300]}")
            out["runs"].append(rec)
            break
        t = statistics.median(ts)
        stats = jax.local_devices()[0].memory_stats() or {}
        rec.update(
            fits=True,
            step_s=t,
            samples_per_s=n * b / t,
            losses=losses,
            peak_bytes_per_device=stats.get("peak_bytes_in_use"),
            model_tflops=None if flops_frame is None else n * b * flops_frame / 1e12,
            mfu=None if flops_frame is None or peak is None else n * b * flops_frame / t / (n * peak),
        )
        log(
            f"[size {n}] per-device batch {b}: {t * 1e3:.1f} ms/step, {rec['samples_per_s']:.2f} samples/s, "
            f"MFU {rec['mfu'] if rec['mfu'] is None else round(rec['mfu'], 3)}, "
            f"peak {(rec['peak_bytes_per_device'] or 0) / 2**30:.1f} GiB/device"
        )
        out["runs"].append(rec)
    return out


# ---------------------------------------------------------------------------------------------- parent side


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spawn(args, spec: dict, env_extra: dict) -> subprocess.Popen:
    env = {
        **os.environ,
        **env_extra,
        "PYTHONPATH": os.pathsep.join(
            [str(REPO_ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else [])
        ),
    }
    cmd = [sys.executable, str(HERE), "--child", json.dumps(spec)]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True)


def _collect(procs, timeout_s: float) -> list:
    out = []
    for p in procs:
        try:
            stdout, _ = p.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            stdout, _ = p.communicate()
            out.append({"error": f"timed out after {timeout_s:.0f}s"})
            continue
        lines = [ln for ln in stdout.splitlines() if ln.startswith("{")]
        out.append(
            json.loads(lines[-1]) if p.returncode == 0 and lines else {"error": f"child exited with {p.returncode}"}
        )
    return out


def _local_devices(args) -> tuple[int, str, dict]:
    """(device count, platform, env for children) without initialising jax's backend in this process."""
    probe = subprocess.run(
        [sys.executable, "-c", "import jax; d = jax.devices(); print(len(d), d[0].platform)"],
        capture_output=True,
        text=True,
        env={**os.environ, **_cpu_env(args.devices)},
    )
    count, platform = probe.stdout.split()
    return int(count), platform, (_cpu_env(args.devices) if platform == "cpu" else {})


def _cpu_env(devices: int) -> dict:
    flags = os.environ.get("XLA_FLAGS", "")
    if "--xla_force_host_platform_device_count" in flags:
        return {}
    return {"XLA_FLAGS": f"{flags} --xla_force_host_platform_device_count={devices}".strip()}


def main(argv=None) -> dict:
    args = _args(argv)
    if args.child is not None:
        res = _child(args)
        print(json.dumps(res), flush=True)
        return res
    config = args.config or ("mint4b_dummy" if args.quick else "mint4b_bridge")
    count, platform, env = _local_devices(args)
    sizes = [s for s in (int(x) for x in args.sizes.split(",")) if s <= count]
    search_sizes = {int(x) for x in args.search_sizes.split(",") if x}
    search = [int(x) for x in args.search_batches.split(",") if x]
    log(
        f"mint4b_scaling: {config} on {count} {platform} device(s); sizes {sizes}, "
        f"per-device batch {args.per_device_batch}"
    )
    res = {
        "benchmark": "mint4b_scaling",
        "config": config,
        "platform": platform,
        "local_devices": count,
        "per_device_batch": args.per_device_batch,
        "sizes": {},
    }
    for n in sizes:
        spec = {
            "config": config,
            "size": n,
            "batch": args.per_device_batch,
            "repeats": args.repeats,
            "remat": args.remat,
            "search": [b for b in search if b > args.per_device_batch] if n in search_sizes else [],
        }
        [r] = _collect([_spawn(args, spec, env)], args.timeout_s)
        r["searched"] = bool(spec["search"])
        res["sizes"][str(n)] = r
    base = res["sizes"].get("1", {}).get("runs", [{}])[0]
    for n, r in res["sizes"].items():
        runs = [x for x in r.get("runs", []) if x.get("fits")]
        if not runs:
            continue
        first = runs[0]
        r["step_s"], r["samples_per_s"], r["mfu"] = first["step_s"], first["samples_per_s"], first["mfu"]
        r["peak_bytes_per_device"] = first["peak_bytes_per_device"]
        r["max_batch_per_device"] = max(x["per_device_batch"] for x in runs) if r["searched"] else None
        if base.get("fits"):
            r["efficiency"] = first["samples_per_s"] / (int(n) * base["samples_per_s"])
    if args.multiprocess > 1:
        n = args.multiprocess
        if n > count:
            res["multiprocess"] = {"error": f"{n} processes need {n} devices, this host has {count}"}
        else:
            res["multiprocess"] = _multiprocess(args, config, n, platform, res["sizes"].get(str(n)))
    print(json.dumps(res), flush=True)
    return res


def _multiprocess(args, config: str, n: int, platform: str, single: dict | None) -> dict:
    port = _free_port()
    spec = {
        "config": config,
        "size": n,
        "batch": args.per_device_batch,
        "repeats": args.repeats,
        "remat": args.remat,
        "processes": n,
    }
    procs = []
    for i in range(n):
        env = {
            "MINT_COORDINATOR_ADDRESS": f"127.0.0.1:{port}",
            "MINT_NUM_PROCESSES": str(n),
            "MINT_PROCESS_ID": str(i),
            "NCCL_NVLS_ENABLE": "0",
        }
        if platform == "cpu":  # one fake device per process, whatever the parent's XLA_FLAGS say
            flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f]
            env["XLA_FLAGS"] = " ".join(flags + ["--xla_force_host_platform_device_count=1"])
        else:
            env["MINT_LOCAL_DEVICE_IDS"] = str(i)
        procs.append(_spawn(args, spec, env))
    outs = _collect(procs, args.timeout_s)
    mp = {"processes": n, "per_process": outs}
    run = (outs[0].get("runs") or [{}])[0]
    if run.get("fits"):
        mp.update(step_s=run["step_s"], samples_per_s=run["samples_per_s"], mfu=run["mfu"])
        ref = ((single or {}).get("runs") or [{}])[0]
        if ref.get("fits"):
            a, b = ref["losses"], run["losses"]
            mp["max_rel_loss_diff_vs_one_process"] = max(abs(x - y) / abs(x) for x, y in zip(a, b))
            mp["step_time_ratio_vs_one_process"] = run["step_s"] / ref["step_s"]
    log(f"multiprocess x{n}: {json.dumps({k: v for k, v in mp.items() if k != 'per_process'})}")
    return mp


if __name__ == "__main__":
    main()
