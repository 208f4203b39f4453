"""Rendering throughput of the MJX tabletop scene: frames per second of each renderer available here.

What it measures
    The Panda tabletop scene (`mint_jax.sim.scene.build_model()`), 'front' camera, in K=4 distinct
    states (cube and target positions, arm posture jittered) cycled over the frames / environments:

        mujoco_gl   `mint_jax.sim.render.render_frames` (MuJoCo C `mujoco.Renderer`, OpenGL through
                    MUJOCO_GL, egl by default; shadows and reflections off) at 64x64 and 128x128:
                    one call draws T frames one after another; ms per frame = elapsed / T, which
                    includes each frame's `mj_forward`. 'setup_s' = the first call (GL context and
                    buffers), not timed. Add --gl-shadows to also time MuJoCo's default scene flags.
        raycam      `mint_jax.sim.raycam.RayCamera` (JAX, `mjx.ray`-based, 'pinhole' method) at
                    64x64: `jit(vmap(render))` over N environments (1, 16; --full adds 256, 1024);
                    returns depth, geom ids and uint8 RGB. frames/s = N / time per call. Also the
                    'mjx' method (plain `mjx.ray` per pixel) at N=1 as a reference (--no-raycam-mjx
                    to skip).
        warp        MJX's Warp batch renderer, if `warp` imports: `mjx.create_render_context`
                    (nworld=N, 'front' only, RGB + depth, visual geom groups 0-2, textures on,
                    shadows off), timed as one jitted `refit_bvh` + `mjx.render` + `get_rgb` /
                    `get_depth` unpacking (what a policy step needs after physics moved the bodies).
                    Its data comes from `vmap(mjx.make_data(impl='warp'))` + `mjx.forward`.

    Not the same pictures: raycam draws the robot's coarse collision geoms (groups 0 and 3, flat
    colours, Lambert shading); Warp and OpenGL draw the visual meshes with textures and lights.

Measurement
    JAX programs are lowered and compiled once (`jax.jit(...).lower(...).compile()`; 'compile_s',
    never timed; for Warp 'compile_s' is the first call, which also builds or loads its kernels —
    faster when the kernel cache, WARP_CACHE_PATH or ~/.cache/warp, is warm), run `--warmup` times,
    then timed `--repeats` times; a repeat dispatches calls back to back until about `--min-time` s
    have passed, then `jax.block_until_ready`. Reported: the median over repeats of elapsed / calls.
    `--budget-s` skips the cases still to run once that many seconds have passed (listed in
    'skipped').

    On the CPU with jax 0.10, MJX needs XLA_FLAGS=--xla_cpu_use_fusion_emitters=false (SIM-NOTES:
    otherwise XLA:CPU compiles it ~500x slower); `mint_jax/sim/flags.py` adds it before jax is
    imported, and only for jaxlib < 0.11 (which rejects the flag).

    Progress goes to stderr; stdout gets exactly one JSON line. Imports nothing from `mint_jax.data`
    (no TensorFlow).

Run
    python benchmarks/mjx_render.py --quick      # CPU smoke run, < 2 min: T=8 GL frames, N=1,4
    python benchmarks/mjx_render.py              # N = 1, 16
    python benchmarks/mjx_render.py --full       # N = 1, 16, 256, 1024 (for a GPU)
    python benchmarks/mjx_render.py --envs 1,64 --skip gl,warp
"""

from __future__ import annotations

import argparse
import contextlib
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

from mint_jax.sim.flags import cpu_mjx_flags  # noqa: E402  (imports no jax)

cpu_mjx_flags()

K_STATES = 4


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def version(pkg: str) -> str | None:
    try:
        return importlib.metadata.version(pkg)
    except importlib.metadata.PackageNotFoundError:
        return None


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="CPU smoke run: N=1,4, T=8, fewer repeats")
    p.add_argument("--full", action="store_true", help="N = 1, 16, 256, 1024")
    p.add_argument("--envs", default=None, help="comma-separated environment counts (overrides --quick/--full)")
    p.add_argument("--size", type=int, default=64, help="raycam / warp image side (default 64)")
    p.add_argument("--gl-sizes", default="64,128", help="mujoco_gl image sides")
    p.add_argument("--gl-frames", type=int, default=None, help="frames per GL call (default 32; 8 quick)")
    p.add_argument("--gl-shadows", action="store_true", help="also time mujoco_gl with MuJoCo's default flags")
    p.add_argument("--skip", default="", help="comma-separated of gl,raycam,warp")
    p.add_argument("--no-raycam-mjx", action="store_true", help="skip the plain-mjx.ray reference at N=1")
    p.add_argument(
        "--ray-chunk",
        type=int,
        default=None,
        help="RayCamera rays per lax.map step (default: 128, smaller for large N)",
    )
    p.add_argument("--repeats", type=int, default=None, help="timed repeats (default 5; 2 quick)")
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--min-time", type=float, default=None, help="seconds per timed repeat (default 0.5; 0.1 quick)")
    p.add_argument("--budget-s", type=float, default=None, help="skip remaining cases after this many seconds")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def timed(fn, args_, *, warmup: int, repeats: int, min_time: float, label: str) -> dict:
    """fn: a compiled / jitted callable. Median over repeats of elapsed / calls."""
    import jax

    for _ in range(warmup):
        jax.block_until_ready(fn(*args_))
    t0 = time.perf_counter()
    jax.block_until_ready(fn(*args_))
    one = time.perf_counter() - t0
    n = max(1, min(1000, math.ceil(min_time / max(one, 1e-6))))
    runs = []
    for _ in range(repeats):
        out = None
        t0 = time.perf_counter()
        for _ in range(n):
            out = fn(*args_)
        jax.block_until_ready(out)
        runs.append((time.perf_counter() - t0) / n)
    sec = statistics.median(runs)
    log(
        f"[{label}] {sec * 1e3:9.3f} ms/call ({n} calls x {repeats} repeats, "
        f"spread {min(runs) * 1e3:.3f}-{max(runs) * 1e3:.3f} ms)"
    )
    return {"sec": sec, "runs_ms": [round(r * 1e3, 4) for r in runs], "calls_per_repeat": n}


def scene_states(m, seed: int):
    """K distinct MuJoCo C states: qpos (K, nq), mocap_pos (K, nmocap, 3)."""
    import mujoco
    import numpy as np

    from mint_jax.sim import scene

    rng = np.random.default_rng(seed)
    q = np.tile(scene.home_qpos(m), (K_STATES, 1))
    q[:, :7] += rng.normal(scale=0.05, size=(K_STATES, 7))
    for name in ("cube_a", "cube_b"):
        adr = m.jnt_qposadr[m.body_jntadr[m.body(name).id]]
        q[:, adr : adr + 2] += rng.uniform(-0.06, 0.06, (K_STATES, 2))
    d = mujoco.MjData(m)
    mocap = np.tile(d.mocap_pos[None], (K_STATES, 1, 1)) if m.nmocap else np.zeros((K_STATES, 0, 3))
    mocap[..., :2] += rng.uniform(-0.05, 0.05, mocap[..., :2].shape)
    return q, mocap


def bench_gl(args, m, q, mocap, results, skipped, out_of_time):
    import mujoco
    import numpy as np

    from mint_jax.sim import render

    T = args.gl_frames or (8 if args.quick else 32)
    qT, mT = q[np.arange(T) % len(q)], mocap[np.arange(T) % len(q)]
    variants = [("shadows_off", False)] + ([("default_flags", True)] if args.gl_shadows else [])
    for s in [int(x) for x in args.gl_sizes.split(",") if x]:
        for vname, shadows in variants:
            label = f"mujoco_gl {vname} {s}x{s}"
            if out_of_time(label):
                continue
            try:
                t0 = time.perf_counter()
                render.render_frames(qT[:1], mocap_pos=mT[:1], size=(s, s), backend="mujoco")
                setup = time.perf_counter() - t0
                r = render._gl_renderer(m, s, s)  # noqa: SLF001 - the renderer render_frames uses
                flags = mujoco.mjtRndFlag
                r.scene.flags[flags.mjRND_SHADOW] = int(shadows)
                r.scene.flags[flags.mjRND_REFLECTION] = int(shadows)
                fn = lambda: render.render_frames(qT, mocap_pos=mT, size=(s, s), backend="mujoco")  # noqa: E731
                res = timed(fn, (), warmup=args.warmup, repeats=args.repeats, min_time=args.min_time, label=label)
                r.scene.flags[flags.mjRND_SHADOW] = 0
                r.scene.flags[flags.mjRND_REFLECTION] = 0
            except Exception as e:  # noqa: BLE001
                log(f"[{label}] unavailable: {type(e).__name__}: {e}")
                skipped.append(f"{label}: {type(e).__name__}: {str(e)[:300]}")
                return
            sec = res["sec"] / T
            results.append(
                {
                    "renderer": "mujoco_gl",
                    "variant": vname,
                    "backend": render.backend(),
                    "size": [s, s],
                    "envs": 1,
                    "frames_per_call": T,
                    "frames_per_s": round(1 / sec, 2),
                    "ms_per_frame": round(sec * 1e3, 4),
                    "setup_s": round(setup, 3),
                    "runs_ms_per_call": res["runs_ms"],
                }
            )


def bench_raycam(args, m, q, mocap, env_counts, results, skipped, out_of_time, on_cpu):
    import jax
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    from mint_jax.sim.raycam import RayCamera

    mx = mjx.put_model(m, impl="jax")
    datas = []
    for k in range(len(q)):
        d = mujoco.MjData(m)
        d.qpos[:], d.mocap_pos[:] = q[k], mocap[k]
        mujoco.mj_forward(m, d)
        datas.append(mjx.put_data(m, d, impl="jax"))
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *datas)
    size = (args.size, args.size)
    cases = [("pinhole", n) for n in env_counts]
    if not args.no_raycam_mjx:
        cases.append(("mjx", 1))
    for method, n in cases:
        label = f"raycam {method} {size[0]}x{size[1]} N={n}"
        if out_of_time(label):
            continue
        cam = RayCamera(m, "front", size, method=method)
        F = int(cam.tri_geom.size)
        budget = 2**24 if on_cpu else 2**27  # elements of one (rays x envs x 3F) intermediate
        cam.chunk = chunk = args.ray_chunk or int(max(8, min(128, budget // max(1, n * 3 * F))))
        ds = jax.tree.map(lambda x: x[jnp.arange(n) % len(q)], stacked)
        fn = jax.jit(jax.vmap(cam.render, in_axes=(None, 0)))
        try:
            t0 = time.perf_counter()
            compiled = fn.lower(mx, ds).compile()
            compile_s = time.perf_counter() - t0
            res = timed(
                compiled, (mx, ds), warmup=args.warmup, repeats=args.repeats, min_time=args.min_time, label=label
            )
        except Exception as e:  # noqa: BLE001 - e.g. out of memory at large N
            log(f"[{label}] failed: {type(e).__name__}: {str(e)[:300]}")
            skipped.append(f"{label}: {type(e).__name__}: {str(e)[:300]}")
            continue
        depth, gid, _ = compiled(mx, ds)
        results.append(
            {
                "renderer": "raycam",
                "method": method,
                "size": list(size),
                "envs": n,
                "frames_per_s": round(n / res["sec"], 2),
                "ms_per_frame": round(res["sec"] / n * 1e3, 4),
                "ms_per_call": round(res["sec"] * 1e3, 4),
                "compile_s": round(compile_s, 2),
                "chunk": chunk,
                "triangles": F,
                "hit_fraction": round(float(jnp.mean(gid >= 0)), 4),
                "runs_ms_per_call": res["runs_ms"],
                "calls_per_repeat": res["calls_per_repeat"],
            }
        )


def bench_warp(args, m, q, mocap, env_counts, results, skipped, out_of_time, extras):
    try:
        import warp

        warp.config.quiet = True  # its banner and per-kernel lines go to stdout otherwise
        import mujoco.mjx.warp as mjxw

        if not mjxw.WARP_INSTALLED:
            raise ImportError("mujoco.mjx.warp.WARP_INSTALLED is False")
    except Exception as e:  # noqa: BLE001
        extras["warp"] = {"available": False, "why": f"{type(e).__name__}: {e}"}
        log(f"[warp] not available: {type(e).__name__}: {e}")
        return
    import jax
    import jax.numpy as jnp
    import numpy as np
    from mujoco import mjx

    extras["warp"] = {"available": True, "warp_lang_version": version("warp-lang")}
    mx = mjx.put_model(m, impl="warp")
    size = (args.size, args.size)
    qj, mj = jnp.asarray(q, jnp.float32), jnp.asarray(mocap, jnp.float32)
    cam = m.camera("front").id
    for n in env_counts:
        label = f"warp {size[0]}x{size[1]} N={n}"
        if out_of_time(label):
            continue
        try:
            t0 = time.perf_counter()

            def make(i):
                d = mjx.make_data(m, impl="warp", naconmax=64, njmax=128)
                return d.replace(qpos=qj[i % len(q)], mocap_pos=mj[i % len(q)])

            ds = jax.jit(lambda i: jax.vmap(mjx.forward, in_axes=(None, 0))(mx, jax.vmap(make)(i)))(jnp.arange(n))
            jax.block_until_ready(ds.qpos)
            rc = mjx.create_render_context(
                mjm=m,
                nworld=n,
                cam_res=(size[1], size[0]),
                render_rgb=True,
                render_depth=True,
                cam_active=["front"],
                enabled_geom_groups=[0, 1, 2],
                use_shadows=False,
            )
            setup_s = time.perf_counter() - t0

            rcp = rc.pytree()

            @jax.jit
            def step(d):
                d = mjx.refit_bvh(mx, d, rcp)
                rgb, depth, d = mjx.render(mx, d, rcp)
                rgb = (mjx.get_rgb(rcp, cam, rgb) * 255 + 0.5).astype(jnp.uint8)
                return rgb, mjx.get_depth(rcp, cam, depth, 10.0) * 10.0, d  # metres, clipped at 10 m

            t0 = time.perf_counter()
            rgb, _, _ = jax.block_until_ready(step(ds))
            first_s = time.perf_counter() - t0
            res = timed(
                lambda: step(ds)[0], (), warmup=args.warmup, repeats=args.repeats, min_time=args.min_time, label=label
            )
        except Exception as e:  # noqa: BLE001
            log(f"[{label}] failed: {type(e).__name__}: {str(e)[:300]}")
            skipped.append(f"{label}: {type(e).__name__}: {str(e)[:300]}")
            continue
        results.append(
            {
                "renderer": "warp",
                "size": list(size),
                "envs": n,
                "frames_per_s": round(n / res["sec"], 2),
                "ms_per_frame": round(res["sec"] / n * 1e3, 4),
                "ms_per_call": round(res["sec"] * 1e3, 4),
                "compile_s": round(first_s, 2),
                "setup_s": round(setup_s, 2),
                "mean_rgb": round(float(np.asarray(rgb).mean()), 2),
                "runs_ms_per_call": res["runs_ms"],
                "calls_per_repeat": res["calls_per_repeat"],
            }
        )


def main(argv=None) -> int:
    args = parse(argv)
    # libraries print to stdout (mjx: "Failed to import warp", Warp's banner): keep stdout for the JSON
    with contextlib.redirect_stdout(sys.stderr):
        result = run(args)
    print(json.dumps(result), flush=True)
    return 0


def run(args) -> dict:
    t_start = time.perf_counter()
    args.repeats = args.repeats or (2 if args.quick else 5)
    args.min_time = args.min_time or (0.1 if args.quick else 0.5)
    default_envs = "1,4" if args.quick else "1,16,256,1024" if args.full else "1,16"
    env_counts = [int(x) for x in (args.envs or default_envs).split(",")]
    skip = set(filter(None, args.skip.split(",")))

    import jax
    import mujoco

    from mint_jax.sim import (
        render,  # noqa: F401 - first, so MUJOCO_GL=egl is set before mujoco is imported
        scene,
    )

    dev = jax.devices()[0]
    on_cpu = dev.platform == "cpu"
    log(
        f"[setup] {dev.platform} {dev.device_kind}; jax {jax.__version__}; mujoco {mujoco.__version__}; "
        f"envs {env_counts}; XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}"
    )
    m = scene.build_model()
    q, mocap = scene_states(m, args.seed)

    results, skipped, extras = [], [], {}

    def out_of_time(what: str) -> bool:
        if args.budget_s and time.perf_counter() - t_start > args.budget_s:
            skipped.append(f"{what}: budget")
            log(f"[budget] skipping {what}")
            return True
        return False

    if "gl" not in skip:
        bench_gl(args, m, q, mocap, results, skipped, out_of_time)
    if "raycam" not in skip:
        bench_raycam(args, m, q, mocap, env_counts, results, skipped, out_of_time, on_cpu)
    if "warp" not in skip:
        bench_warp(args, m, q, mocap, env_counts, results, skipped, out_of_time, extras)

    cpu_name = None
    try:
        with open("/proc/cpuinfo") as f:
            cpu_name = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), None)
    except OSError:
        pass
    result = {
        "benchmark": "mjx_render",
        "device": dev.device_kind,
        "platform": dev.platform,
        "device_count": jax.device_count(),
        "cpu": cpu_name,
        "cpu_count": os.cpu_count(),
        "jax_version": jax.__version__,
        "jaxlib_version": version("jaxlib"),
        "mujoco_version": mujoco.__version__,
        "mujoco_mjx_version": version("mujoco-mjx"),
        "python": platform.python_version(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "mujoco_gl": os.environ.get("MUJOCO_GL"),
        "scene": {"nq": m.nq, "ngeom": m.ngeom, "nmeshface": int(m.nmeshface), "camera": "front", "states": K_STATES},
        "timing": {
            "repeats": args.repeats,
            "warmup": args.warmup,
            "min_time_s": args.min_time,
            "statistic": "median over repeats of (elapsed / calls) after block_until_ready",
        },
        "quick": args.quick,
        "full": args.full,
        "results": results,
        "skipped": skipped,
        **extras,
        "total_s": round(time.perf_counter() - t_start, 1),
    }
    return result


if __name__ == "__main__":
    sys.exit(main())
