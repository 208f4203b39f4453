"""The `mint` command.

    mint data inspect --dataset DIR [--json] [--plot PNG]          DIR: RLDS, LeRobot v2.1/v3.0, hf://datasets/...
    mint data stats   --dataset DIR [--dataset DIR ...] --out norm_stats.json
    mint convert sdat-torch --checkpoint DIR|hf://OWNER/NAME --out CKPT_DIR   (or --state-dict PATH --config PATH)
    mint convert openpi --checkpoint DIR --out CKPT_DIR [--config mint4b_libero] [--expert-from-checkpoint]
    mint tokenizer encode --checkpoint CKPT_DIR --actions IN.npy --out OUT.npz
    mint tokenizer decode --checkpoint CKPT_DIR --tokens IN.npz --out OUT.npz
    mint train tokenizer --config NAME --workdir DIR [--steps N] [--resume | --overwrite]
    mint train policy --config NAME --workdir DIR [--tokenizer CKPT] [--steps N] [...]
    mint sim demos --task NAME [--task ...] --episodes N --out DIR
    mint eval mjx --checkpoint CKPT [--task NAME ...] --num-envs N --episodes-per-task M --out DIR
    mint serve --checkpoint CKPT [--host 127.0.0.1] [--port 8000] [--layout libero|generic] [--replan-every K]
    mint quickstart [--out runs/quickstart]
    mint ablate --study scales|horizon|objective|ensemble [--seeds 3] [--out runs/ablate]

Bad input ends with one `mint: error: ...` line naming the file/key/episode, exit status 2, and no
traceback (set MINT_DEBUG=1 for one); Ctrl-C exits 130. `main` returns the status; the table of
exit codes is in `mint_jax/errors.py`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from mint_jax.errors import EXIT_INPUT, EXIT_INTERRUPTED, EXIT_OK, ConfigError, MintError


def _key_mapping(pairs):
    out = {}
    for p in pairs or []:
        if "=" not in p:
            raise ConfigError(f"--keys expects NAME=PATH pairs (e.g. action=action), got '{p}'")
        k, v = p.split("=", 1)
        out[k] = v
    return out or None


def _specs(args):
    from mint_jax.data.config import DatasetSpec

    return [
        DatasetSpec(
            path=p,
            split=args.split,
            layout=args.layout,
            keys=_key_mapping(args.keys),
            gripper_open=args.gripper_open,
            gripper_closed=args.gripper_closed,
        )
        for p in args.dataset
    ]


def cmd_data_inspect(args) -> int:
    from mint_jax.data.dataset import open_dataset
    from mint_jax.data.summary import plot_dataset, summarize

    ds = open_dataset(_specs(args)[0])
    if args.episodes is not None:
        from mint_jax.data.summary import list_episodes

        eps = list_episodes(ds, args.episodes or None)
        if args.json:
            print(json.dumps(eps))
            return 0
        for e in eps:
            print(f"{e['episode_id']}  {e['steps']:4d} steps  {e['language']!r}  {e['file_path']}")
        print(f"{len(eps)} episodes; one alone: --set 'data.datasets.0.include=^ID$' (DatasetSpec(include=('^ID$',)))")
        return 0
    info = summarize(ds, progress=not args.json)
    if args.json:
        print(json.dumps(info))
        return 0
    print(f"{info['dataset']} ({info['layout']} layout) at {info['path']}, split '{info['split']}'")
    print(
        f"  episodes {info['num_episodes']}, steps {info['num_steps']}, frames {info['num_frames']} "
        f"(episode length {info['episode_length']['min']}-{info['episode_length']['max']}, "
        f"mean {info['episode_length']['mean']:.1f}); {info['num_files']} files"
    )
    print(f"  cameras {info['cameras']}, state dim {info['state_dim']}")
    print(f"  {info['num_instructions']} instructions, e.g.:")
    for s in info["sample_instructions"]:
        print(f"    - {s!r}")
    print("  features:")
    for k, v in info["features"].items():
        enc = f" {v['encoding']}" if "encoding" in v else ""
        print(f"    {k:42s} {v['dtype']:8s} {tuple(v['shape'])}{enc}")
    out = args.plot or f"{info['dataset']}_{info['split']}_inspect.png"
    print(f"  plot: {plot_dataset(ds, out)}")
    return 0


def cmd_data_stats(args) -> int:
    from mint_jax.data.dataset import open_dataset
    from mint_jax.data.stats import compute_norm_stats

    datasets = [open_dataset(s) for s in _specs(args)]
    stats = compute_norm_stats(datasets, state_min_range=args.state_min_range)
    stats.save(args.out)
    print(f"wrote {args.out}: {stats.metadata['num_frames']} frames from {', '.join(d.name for d in datasets)}")
    return 0


def _add_dataset_args(p, multiple: bool):
    p.add_argument(
        "--dataset",
        required=True,
        action="append" if multiple else None,
        help="RLDS dataset folder (e.g. .../bridge_dataset or .../libero_10_no_noops), a LeRobot v2.1/v3.0 dataset "
        "folder (read through an RLDS copy converted once into ~/.cache/mint_jax or $MINT_CACHE_DIR), or "
        "hf://datasets/OWNER/NAME[@REV][/FOLDER] of either" + (" (repeat for several)" if multiple else ""),
    )
    p.add_argument("--split", default="train", help="TFDS split, slices allowed (default: train)")
    p.add_argument(
        "--layout",
        default="auto",
        help="auto (detected) | generic (needs --keys) | bridge | libero | lerobot_libero | lerobot_libero_openpi | "
        "metaworld[_rgb] | mint_sim[_rgb]",
    )
    p.add_argument(
        "--keys",
        nargs="*",
        metavar="NAME=PATH",
        help="generic layout: action=... state=... [language=...] [image.CAM=...] (paths inside steps, '/'-separated; "
        "LeRobot names with '.' -> '/', e.g. observation/images/cam)",
    )
    p.add_argument("--gripper-open", type=float, default=1.0, help="generic: raw gripper value for open")
    p.add_argument("--gripper-closed", type=float, default=0.0, help="generic: raw gripper value for closed")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mint", description="MINT in JAX: data, training, evaluation.")
    sub = parser.add_subparsers(dest="command", required=True)
    data = sub.add_parser("data", help="inspect RLDS or LeRobot datasets, compute normalisation statistics")
    dsub = data.add_subparsers(dest="data_command", required=True)

    p = dsub.add_parser("inspect", help="schema, sizes, sample instructions (+ a PNG of frames/actions)")
    _add_dataset_args(p, multiple=False)
    p.add_argument("--json", action="store_true", help="print one JSON object instead (no plot)")
    p.add_argument("--plot", help="PNG path (default: ./<dataset>_<split>_inspect.png)")
    p.add_argument(
        "--episodes",
        nargs="?",
        const="",
        default=None,
        metavar="REGEX",
        help="list the episodes (id, steps, instruction, file), optionally those matching REGEX as an include filter",
    )
    p.set_defaults(func=cmd_data_inspect)

    p = dsub.add_parser("stats", help="mean/std/q01/q99 of state and actions -> norm_stats.json")
    _add_dataset_args(p, multiple=True)
    p.add_argument("--out", required=True, help="output JSON (openpi norm_stats.json layout)")
    p.add_argument(
        "--state-min-range",
        type=float,
        default=0.0,
        metavar="R",
        help="widen state q01..q99 ranges narrower than R (dataset units) to R: near-constant "
        "dims are then not noise amplifiers (default 0: off)",
    )
    p.set_defaults(func=cmd_data_stats)

    # Other command groups register themselves (each module owns its commands).
    from mint_jax.commands import tokenizer as tokenizer_commands
    from mint_jax.commands import train as train_commands

    convert = sub.add_parser("convert", help="convert checkpoints of other implementations")
    convert_sub = convert.add_subparsers(dest="convert_command", required=True)
    tokenizer_commands.register_convert(convert_sub)
    from mint_jax.commands import convert as interop_commands

    interop_commands.register_convert(convert_sub)
    tok = sub.add_parser("tokenizer", help="encode action chunks to SDAT tokens, decode tokens to actions")
    tokenizer_commands.register_tokenizer(tok.add_subparsers(dest="tokenizer_command", required=True))
    train = sub.add_parser("train", help="train the tokenizer or a policy")
    train_commands.register(train.add_subparsers(dest="train_command", required=True))

    from mint_jax import quickstart
    from mint_jax.commands import eval as eval_commands
    from mint_jax.commands import serve as serve_commands
    from mint_jax.commands import sim as sim_commands

    sim = sub.add_parser("sim", help="MJX simulation: scripted demonstrations")
    sim_commands.register(sim.add_subparsers(dest="sim_command", required=True))
    ev = sub.add_parser("eval", help="closed-loop policy evaluation")
    eval_commands.register(ev.add_subparsers(dest="eval_command", required=True))
    serve_commands.register(sub)
    quickstart.register(sub)
    from mint_jax.quickstart import ablate

    ablate.register(sub)
    return parser


MJX_COMMANDS = ("sim", "eval", "quickstart", "ablate")


def cpu_mjx_flags() -> None:
    """MJX on CPU needs an XLA flag before jax is imported (`sim/flags.py`)."""
    from mint_jax.sim.flags import cpu_mjx_flags as set_flags

    set_flags()


def main(argv=None) -> int:
    """Run one `mint` command; returns its exit status (0, 2 or 130: the table in `mint_jax/errors.py`)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in MJX_COMMANDS:
        cpu_mjx_flags()
    try:
        try:
            args = build_parser().parse_args(argv)
        except SystemExit as e:  # argparse has printed the usage error (status 2) or --help (0)
            return e.code if isinstance(e.code, int) else EXIT_INPUT
        if isinstance(getattr(args, "dataset", None), str):
            args.dataset = [args.dataset]
        return args.func(args)
    except MintError as e:
        if os.environ.get("MINT_DEBUG"):
            raise
        print(f"mint: error: {e}", file=sys.stderr)
        return e.exit_code
    except BrokenPipeError:  # `mint ... | head`
        sys.stderr.close()
        return EXIT_OK
    except KeyboardInterrupt:
        print("mint: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
