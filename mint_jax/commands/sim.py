"""`mint sim ...` subcommands.

    mint sim demos --task NAME [--task ...] --episodes N --out DIR [--seed S] [--image-size S]
                   [--batch-envs B] [--overwrite]
    mint sim demos --env metaworld --tasks mt50|mt10|NAME... --episodes-per-task N --out DIR [--seed S]
                   [--image-size S] [--overwrite]

Writes the scripted experts' successful episodes as an RLDS dataset (`sim/demos.py`) under
`DIR/1.0.0`; the data layer reads it with layout auto-detection (`mint_sim`, or `mint_sim_rgb` with
`--image-size`, which renders the front and wrist cameras on the CPU with MuJoCo's renderer).
`--env metaworld` runs MetaWorld's own scripted experts in `.venv-metaworld` (`make metaworld-env`;
`eval/metaworld.py`): DIR/npz/<task>.npz holds every episode, DIR/1.0.0 the successful ones (layout
`metaworld`, or `metaworld_rgb` with `--image-size`: the corner2 camera).
"""

from __future__ import annotations

import json
import pathlib
import time

from mint_jax.errors import ConfigError


def cmd_metaworld_demos(args) -> int:
    from mint_jax.eval import metaworld

    if args.task or args.episodes is not None:
        raise ConfigError("--env metaworld takes --tasks and --episodes-per-task (not --task / --episodes)")
    if args.episodes_per_task is None:
        raise ConfigError("--env metaworld needs --episodes-per-task N")
    tasks = metaworld.resolve_tasks(args.tasks)
    out = pathlib.Path(args.out)
    if (out / "1.0.0").exists() and not args.overwrite:
        raise ConfigError(f"{out / '1.0.0'} exists: pass --overwrite to replace it, or another --out")
    run = metaworld.collect_demos(
        tasks,
        args.episodes_per_task,
        out_npz=out / "npz",
        seed=args.seed,
        image_size=args.image_size,
        progress=not args.no_progress,
    )
    episodes, stats = metaworld.read_npz(tasks, out / "npz")
    t0 = time.monotonic()
    path = metaworld.write_demos(episodes, out, overwrite=args.overwrite)
    k, n, (lo, hi) = metaworld.expert_rate(stats)
    summary = {"env": "metaworld", "seed": args.seed, "seconds_experts": run["seconds"]}
    summary |= {"seconds_rlds": time.monotonic() - t0, "tasks": stats}
    (path / "expert_stats.json").write_text(json.dumps(summary, indent=2))
    failed = {t: v["attempts"] - v["successes"] for t, v in stats.items() if v["successes"] < v["attempts"]}
    print(
        f"mint: wrote {len(episodes)} MetaWorld demonstrations ({sum(len(e['action']) for e in episodes)} steps, "
        f"{len(tasks)} tasks) to {path} in {run['seconds']:.0f} s; experts succeeded {k}/{n} "
        f"({100 * k / n:.1f}%, 95% CI {100 * lo:.1f}-{100 * hi:.1f}%); {n - k} failed episodes left out"
        + (f": {', '.join(f'{t} {c}' for t, c in failed.items())}" if failed else "")
    )
    return 0


def cmd_demos(args) -> int:
    if args.env == "metaworld":
        return cmd_metaworld_demos(args)
    if args.tasks or args.episodes_per_task is not None:
        raise ConfigError("--tasks / --episodes-per-task are for --env metaworld; MJX takes --task and --episodes")
    if args.episodes is None:
        raise ConfigError("mint sim demos needs --episodes N")
    from mint_jax.sim import demos, tasks

    version = pathlib.Path(args.out) / "1.0.0"  # the folder `write_demos` writes
    if version.exists() and not args.overwrite:  # before the rollouts, not after them
        raise ConfigError(f"{version} exists: pass --overwrite to replace it, or another --out")
    names = args.task or list(tasks.DEFAULT_SUITE)
    if args.recovery_from:  # the policy drives, the expert finishes (`eval/recovery.py`)
        from mint_jax.eval.recovery import collect_recovery
        from mint_jax.policy.api import Policy
        from mint_jax.policy.weights import MintCheckpoint

        if args.noise:
            raise ConfigError("--noise is for the expert's own demonstrations, not with --recovery-from")
        ckpt = MintCheckpoint.parse(args.recovery_from)
        policy = Policy.load(ckpt.path, step=ckpt.step)
        eps, stats = collect_recovery(
            policy,
            names,
            args.episodes,
            seed=args.seed,
            max_switch=args.max_switch,
            impl=args.impl,
            progress=not args.no_progress,
        )
    else:
        eps, stats = demos.collect(
            names,
            args.episodes,
            seed=args.seed,
            batch_envs=args.batch_envs,
            noise=args.noise,
            progress=not args.no_progress,
            impl=args.impl,
        )
    path = demos.write_demos(
        eps, args.out, image_size=args.image_size, overwrite=args.overwrite, progress=not args.no_progress
    )
    (path / "expert_stats.json").write_text(json.dumps(stats, indent=2))
    rates = ", ".join(f"{k} {v['successes']}/{v['attempts']}" for k, v in stats.items())
    print(
        f"mint: wrote {len(eps)} demonstrations ({sum(len(e) for e in eps)} steps) to {path}; expert successes: {rates}"
    )
    return 0


def register(sub) -> None:
    p = sub.add_parser("demos", help="scripted expert demonstrations in MJX or MetaWorld -> an RLDS dataset")
    p.add_argument("--env", default="mjx", choices=("mjx", "metaworld"), help="the simulator (default: mjx)")
    p.add_argument("--task", action="append", help="MJX task name (repeat; default: the default suite)")
    p.add_argument("--episodes", type=int, default=None, help="MJX: episodes attempted per task")
    p.add_argument("--tasks", nargs="+", default=None, help="metaworld: mt50 | mt10 | task names (default mt50)")
    p.add_argument("--episodes-per-task", type=int, default=None, help="metaworld: episodes attempted per task")
    p.add_argument("--out", required=True, help="dataset folder (the version folder 1.0.0 goes inside)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--image-size",
        type=int,
        default=0,
        help="render front + wrist cameras at SxS (CPU MuJoCo renderer); 0: state only",
    )
    p.add_argument(
        "--noise",
        type=float,
        default=0.0,
        help="DART-style: std (metres) added to each executed displacement; the clean expert action is recorded",
    )
    p.add_argument(
        "--recovery-from",
        metavar="CKPT[@STEP]",
        default=None,
        help="recovery demonstrations: this MINT policy drives each episode for a random number of steps, the "
        "expert finishes it from there; its successful continuations are written (eval/recovery.py)",
    )
    p.add_argument(
        "--max-switch",
        type=float,
        default=0.7,
        help="--recovery-from: the expert takes over before this fraction of the task's horizon (default 0.7)",
    )
    p.add_argument("--batch-envs", type=int, default=64, help="episodes simulated in parallel")
    p.add_argument(
        "--impl",
        default="auto",
        choices=("auto", "jax", "warp", "c"),
        help="MJX: the physics (auto: MuJoCo C on a CPU, MJX-JAX on an accelerator; `mint eval mjx --impl`)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset version")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_demos)
