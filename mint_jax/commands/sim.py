"""`mint sim ...` subcommands.

    mint sim demos --task NAME [--task ...] --episodes N --out DIR [--seed S] [--image-size S]
                   [--batch-envs B] [--overwrite]

Writes the scripted experts' successful episodes as an RLDS dataset (`sim/demos.py`) under
`DIR/1.0.0`; the data layer reads it with layout auto-detection (`mint_sim`, or `mint_sim_rgb` with
`--image-size`, which renders the front and wrist cameras on the CPU with MuJoCo's renderer).
"""

from __future__ import annotations

import json
import pathlib

from mint_jax.errors import ConfigError


def cmd_demos(args) -> int:
    from mint_jax.sim import demos, tasks

    version = pathlib.Path(args.out) / "1.0.0"  # the folder `write_demos` writes
    if version.exists() and not args.overwrite:  # before the rollouts, not after them
        raise ConfigError(f"{version} exists: pass --overwrite to replace it, or another --out")
    names = args.task or list(tasks.DEFAULT_SUITE)
    eps, stats = demos.collect(
        names,
        args.episodes,
        seed=args.seed,
        batch_envs=args.batch_envs,
        noise=args.noise,
        progress=not args.no_progress,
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
    p = sub.add_parser("demos", help="scripted expert demonstrations in MJX -> an RLDS dataset")
    p.add_argument("--task", action="append", help="task name (repeat; default: the default suite)")
    p.add_argument("--episodes", type=int, required=True, help="episodes attempted per task")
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
    p.add_argument("--batch-envs", type=int, default=64, help="episodes simulated in parallel")
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset version")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_demos)
