"""LIBERO in MJX-Warp (`sim/libero/env.py`): env steps per second at several batch sizes, against the reference.

    python benchmarks/libero_mjx.py --bundle DIR [--envs 1,64,1024,4096] [--steps 10] [--repeats 2]

DIR: a task bundle (`eval/clients/libero_export.py`, or its `write_portable` form for another machine). Each size
resets N episodes (the task's init states, cycled), compiles one env step (controller + 25 physics substeps per
env), then times `--steps` steps `--repeats` times (the best repeat counts). What is measured is the physics and
the controller: no policy, no cameras (the reference figure beside it is also without cameras: the bundle's
meta.json "timing", written by `libero_export.py --time-steps N` on one core of the machine that exported it).
Prints one JSON object; a size that fails (memory, a time limit) records its error and the next one runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bundle", required=True)
    ap.add_argument("--envs", default="1,64,1024,4096")
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    import jax
    import numpy as np

    from mint_jax.sim.libero.env import LiberoEnv
    from mint_jax.sim.libero.task import LiberoTask

    task = LiberoTask.load(args.bundle)
    env = LiberoEnv(task)
    dev = jax.devices()[0]
    out = {
        "benchmark": "libero_mjx",
        "task": f"{task.meta['suite']}/{task.meta['task_id']}",
        "device": getattr(dev, "device_kind", str(dev)),
        "platform": dev.platform,
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "jax": jax.__version__,
        "substeps": task.substeps,
        "reference": task.meta.get("timing"),
        "sizes": {},
    }
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    rng = np.random.default_rng(0)
    for n in [int(x) for x in args.envs.split(",")]:
        row = {}
        try:
            init = task.init_states[np.arange(n) % len(task.init_states)]
            t0 = time.perf_counter()
            s = reset(init)
            jax.block_until_ready(s.data.qpos)
            row["reset_s"] = round(time.perf_counter() - t0, 2)
            actions = np.clip(rng.normal(0, 0.3, (args.steps, n, 7)), -1, 1).astype(np.float32)
            t0 = time.perf_counter()
            s = step(s, actions[0])
            jax.block_until_ready(s.data.qpos)
            row["compile_and_first_step_s"] = round(time.perf_counter() - t0, 2)
            best = None
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                for a in actions:
                    s = step(s, a)
                jax.block_until_ready(s.data.qpos)
                dt = time.perf_counter() - t0
                best = dt if best is None else min(best, dt)
            row["seconds"] = round(best, 3)
            row["env_steps_per_s"] = round(n * args.steps / best, 1)
            row["physics_steps_per_s"] = round(n * args.steps * task.substeps / best, 1)
            row["finite"] = bool(np.isfinite(np.asarray(s.data.qpos)).all())
            ref = (out["reference"] or {}).get("env_steps_per_s")
            if ref:
                row["x_reference_core"] = round(row["env_steps_per_s"] / ref, 1)
        except Exception as e:  # the next size still runs
            row["error"] = f"{type(e).__name__}: {str(e)[:300]}"
        out["sizes"][str(n)] = row
        print(json.dumps({"size": n, **row}), file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
