"""Where a traced program's device time goes: a summary of a `jax.profiler.trace(..., create_perfetto_trace=True)`
folder (prints one JSON line; no TensorBoard needed).

    python benchmarks/trace_summary.py TRACE_DIR [--calls N] [--top 25] [--device /device:GPU:0]

For the device's kernels (the threads named `Stream ...` of the process named `--device`; on the CPU, `--device
/host:CPU`, XLA's thunks on its `tf_XLA...` threads): their count and time per
call (`--calls`: how many calls of the program the trace holds), the device's busy time (the union of the kernels'
intervals) against the wall time between the first kernel's start and the last one's end (what is left is idle:
the host not issuing work fast enough, e.g. per-kernel launch cost), the time by kind (matmul, attention, XLA
fusion, copy, other) and the kernels that take the most time. `mint4b.py --trace DIR` writes such folders.
"""

from __future__ import annotations

import argparse
import collections
import gzip
import json
import pathlib
import sys

KINDS = (  # (kind, substrings of a kernel's name, lower case), first match wins
    ("attention", ("fmha", "flash", "attention", "cudnn")),
    ("matmul", ("gemm", "cublas", "xmma", "cutlass", "matmul", "wgmma", "sm90_", "sm80_", "triton_gemm", "dot")),
    ("copy", ("memcpy", "memset", "copy")),
    ("reduce", ("reduce", "reduction")),
    ("fusion", ("fusion", "loop_", "input_", "transpose", "concatenate", "convert", "broadcast", "triton")),
)


def kind_of(name: str) -> str:
    low = name.lower()
    for kind, keys in KINDS:
        if any(k in low for k in keys):
            return kind
    return "other"


def find_trace(path: pathlib.Path) -> pathlib.Path:
    if path.is_file():
        return path
    found = sorted(path.rglob("perfetto_trace.json.gz")) or sorted(path.rglob("*.trace.json.gz"))
    if not found:
        sys.exit(f"trace_summary: no perfetto_trace.json.gz under {path} (was it written with create_perfetto_trace?)")
    return found[-1]


def load_events(path: pathlib.Path) -> list[dict]:
    with gzip.open(path, "rt") as f:
        data = json.load(f)
    return data["traceEvents"] if isinstance(data, dict) else data


def union_us(intervals) -> float:
    total, end = 0.0, -float("inf")
    for s, e in sorted(intervals):
        if e <= end:
            continue
        total += e - max(s, end)
        end = e
    return total


SKIP = ("ThreadpoolListener", "end: ", "ThunkExecutor")  # the CPU runtime's own markers, not work


def summarize(events: list[dict], device: str, calls: int, top: int) -> dict:
    procs = {e["pid"]: e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"}
    threads = {
        (e["pid"], e["tid"]): e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "thread_name"
    }
    pids = [p for p, n in procs.items() if n.startswith(device)]
    if not pids:
        return {"error": f"no process named {device!r} in the trace; processes: {sorted(set(procs.values()))}"}
    xs = [e for e in events if e.get("ph") == "X" and e.get("pid") in pids]
    prefix = "tf_XLA" if device.startswith("/host") else "Stream"
    stream = [
        e for e in xs if threads.get((e["pid"], e.get("tid")), "").startswith(prefix) and not e["name"].startswith(SKIP)
    ]
    kernels = stream or [e for e in xs if threads.get((e["pid"], e.get("tid")), "") not in ("XLA Modules", "XLA Ops")]
    modules = [e for e in xs if threads.get((e["pid"], e.get("tid")), "") == "XLA Modules"]
    if not kernels:
        return {"error": f"no kernel events on {device!r}; threads: {sorted(set(threads.values()))}"}
    spans = [(e["ts"], e["ts"] + e["dur"]) for e in kernels]
    busy = union_us(spans)
    wall = max(e for _, e in spans) - min(s for s, _ in spans)
    by_name = collections.defaultdict(lambda: [0, 0.0])
    by_kind = collections.defaultdict(lambda: [0, 0.0])
    for e in kernels:
        by_name[e["name"]][0] += 1
        by_name[e["name"]][1] += e["dur"]
        k = by_kind[kind_of(e["name"])]
        k[0] += 1
        k[1] += e["dur"]
    ms = 1e-3 / calls
    out = {
        "calls": calls,
        "kernels_per_call": len(kernels) / calls,
        "kernel_ms_per_call": sum(e["dur"] for e in kernels) * ms,
        "busy_ms_per_call": busy * ms,
        "wall_ms_per_call": wall * ms,
        "idle_fraction": 1.0 - busy / wall if wall else 0.0,
        "by_kind_ms_per_call": {k: round(v[1] * ms, 4) for k, v in sorted(by_kind.items(), key=lambda kv: -kv[1][1])},
        "by_kind_kernels_per_call": {k: v[0] / calls for k, v in by_kind.items()},
        "top": [
            {"name": n[:120], "kind": kind_of(n), "count_per_call": c / calls, "ms_per_call": round(t * ms, 4)}
            for n, (c, t) in sorted(by_name.items(), key=lambda kv: -kv[1][1])[:top]
        ],
    }
    if modules:
        per = collections.defaultdict(list)
        for e in modules:
            per[e["name"]].append(e["dur"] * 1e-3)
        out["modules_ms"] = {n[:80]: sorted(v) for n, v in per.items()}
    short = [e["dur"] for e in kernels if e["dur"] < 5.0]
    out["kernels_under_5us_per_call"] = len(short) / calls
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("trace", type=pathlib.Path, help="a jax.profiler.trace folder or its perfetto_trace.json.gz")
    ap.add_argument("--calls", type=int, default=1, help="calls of the program the trace holds (figures per call)")
    ap.add_argument("--top", type=int, default=25)
    ap.add_argument("--device", default="/device:GPU:0", help="process name prefix of the device")
    args = ap.parse_args()
    path = find_trace(args.trace)
    res = {"trace": str(path), **summarize(load_events(path), args.device, args.calls, args.top)}
    print(json.dumps(res))


if __name__ == "__main__":
    main()
