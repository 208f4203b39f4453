"""`mint train ...` subcommands.

    mint train tokenizer --config NAME --workdir DIR [--steps N] [--resume | --overwrite]
                         [--dataset DIR ...] [--norm-stats FILE] [--data-root DIR] [--recipe R]
                         [--codebook-mode {reference,paper}]
                         [--batch-size B] [--seed S] [--checkpoint-every K] [--log-every K]
                         [--eval-chunks N] [--no-progress] [--wandb {off,offline,online}]
                         [--set KEY=VALUE ...] [--print-config]

    mint train policy --config NAME --workdir DIR [--tokenizer CKPT] [--steps N] [--resume | --overwrite]
                      [--init-from CKPT[@STEP]] [--norm-stats FILE]
                      [--dataset DIR ...] [--data-root DIR] [--batch-size B] [--seed S]
                      [--checkpoint-every K] [--log-every K] [--eval-every K] [--no-progress]
                      [--wandb {off,offline,online}] [--fsdp N] [--init-from-openpi DIR] [--freeze WHAT]
                      [--set KEY=VALUE ...] [--print-config]

Tokenizer presets are in `configs/tokenizer.py` (`sdat_libero`, `sdat_calvin`, `sdat_metaworld`,
`sdat_bridge`, `sdat_dummy`); policy presets in `configs/policy.py` (`mint30m_libero`,
`mint30m_zero_libero`, `mint30m_sim`, `mint30m_dummy`, `mint30m_zero_dummy`, `mint30m_sim_dummy`).

The effective config: the preset (`--config`, with `--data-root` and `--recipe`, its arguments: `--recipe`
rebuilds the optimizer, `--set recipe=...` only renames it), `--dataset` (a new list of datasets), then the
alias flags and `--set KEY=VALUE` (`mint_jax/overrides.py`): every flag in ALIASES / SWITCHES below is a name
for one or two `--set`s (`--batch-size 8` is `--set data.batch_size=8`; `--norm-stats F` sets
`data.datasets.N.norm_stats` of every dataset N), applied in that order, `--set`s last (the last of one field
wins). The command prints the fields that differ from the preset and trains; the trainer writes the config to
WORKDIR/config.json. `--print-config` prints the whole effective config as JSON and exits (no WORKDIR needed).
"""

from __future__ import annotations

import json
import pathlib

from mint_jax.errors import ConfigError
from mint_jax.overrides import Override, apply, describe
from mint_jax.policy.frozen_tokenizer import TokenizerMismatch

# flag (argparse dest) -> the config field it sets
_COMMON = {
    "steps": "steps",
    "seed": "seed",
    "checkpoint_every": "checkpoint_every",
    "log_every": "log_every",
    "batch_size": "data.batch_size",
    "data_streams": "data.streams",
}
ALIASES = {
    "tokenizer": {**_COMMON, "eval_chunks": "eval_chunks", "codebook_mode": "sdat.codebook_mode"},
    "policy": {
        **_COMMON,
        "eval_every": "eval_every",
        "tokenizer": "tokenizer",
        "init_from_openpi": "init_from_openpi",
        "init_from": "init_from",
        "fsdp": "fsdp",
        "freeze": "policy.freeze",
    },
}
# on/off flag -> the fields it sets when given
SWITCHES = {
    "tokenizer": {},
    "policy": {
        "no_openpi_init": {"init_from_openpi": None, "expert_from_openpi": False},
        "expert_from_openpi": {"policy.expert_adarms": True, "expert_from_openpi": True},
    },
}


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def cli_overrides(args, command: str, cfg) -> list[Override]:
    """The alias flags given (in the table's order), then every `--set`, as overrides of `cfg`."""
    out = [
        Override.typed(path, getattr(args, dest), f"{_flag(dest)} {getattr(args, dest)}")
        for dest, path in ALIASES[command].items()
        if getattr(args, dest, None) is not None
    ]
    if getattr(args, "norm_stats", None):  # one file for every dataset of the mixture
        out += [
            Override.typed(f"data.datasets.{i}.norm_stats", str(args.norm_stats), f"--norm-stats {args.norm_stats}")
            for i in range(len(cfg.data.datasets))
        ]
    for dest, fields in SWITCHES[command].items():
        if getattr(args, dest, False):
            out += [Override.typed(path, value, _flag(dest)) for path, value in fields.items()]
    return out + [Override.parse(a) for a in getattr(args, "overrides", None) or ()]


def effective_config(args, command: str):
    """(the preset, the effective config) of `mint train <command>`'s arguments."""
    if command == "tokenizer":
        from mint_jax.configs.tokenizer import get_preset

        preset = get_preset(args.config, data_root=args.data_root, recipe=args.recipe)
    else:
        from mint_jax.configs.policy import get_preset

        preset = get_preset(args.config, data_root=args.data_root)
    cfg = preset.with_datasets(args.dataset) if args.dataset else preset
    return preset, apply(cfg, cli_overrides(args, command, cfg))


def _announce(args, preset, cfg) -> bool:
    """--print-config: print the whole config as JSON (True: do not train); else one line of what was overridden."""
    if args.print_config:
        print(json.dumps(cfg.to_dict(), indent=2))
        return True
    if not args.workdir:
        raise ConfigError("--workdir is required (only --print-config runs without one)")
    diff = describe(preset, cfg)
    print(
        f"mint: config {args.config}"
        + (f" with {diff}" if diff else " (the preset as is)")
        + f"; the full config goes to {pathlib.Path(args.workdir) / 'config.json'}",
        flush=True,
    )
    return False


def _run(args, kind: str, metrics, unit: str) -> int:
    """`mint train tokenizer|policy`: the effective config, the run, its one summary line."""
    preset, cfg = effective_config(args, kind)
    if _announce(args, preset, cfg):
        return 0
    from mint_jax.train import policy, tokenizer
    from mint_jax.train.distributed import initialize_from_args

    train = {"tokenizer": tokenizer.train, "policy": policy.train}[kind]
    initialize_from_args(args)
    try:
        s = train(
            cfg,
            args.workdir,
            resume=args.resume,
            overwrite=args.overwrite,
            progress=not args.no_progress,
            wandb=args.wandb,
        )
    except TokenizerMismatch as e:
        if e.pcfg is None or e.scfg is None:
            raise
        raise ConfigError(f"{e}; {fitting_presets(e)}") from None
    if s["trained_steps"]:
        last = s.get("last") or {}
        tput = s.get(f"{unit}_per_s")
        print(
            f"mint: trained {cfg.name} steps {s['start_step']}..{s['step']} in {s['seconds']:.1f}s"
            + (metrics(last) if "total" in last else "")
            + (f", {tput:,.0f} {unit}/s (after the first step)" if tput else "")
            + f"; checkpoint {s['checkpoint']}"
        )
    return 0


def fitting_presets(e: TokenizerMismatch) -> str:
    """The presets that would fit: tokenizer presets for this policy, policy presets for this tokenizer."""
    from mint_jax.configs import policy as policy_presets
    from mint_jax.configs import tokenizer as tokenizer_presets

    toks = tokenizer_presets.presets_fitting(policy_presets.token_layout(e.pcfg), e.horizon)
    pols = policy_presets.presets_fitting(tokenizer_presets.token_layout(e.scfg), e.scfg.horizon)
    return (
        f"tokenizer presets that fit this policy: {', '.join(toks) or 'none'}; "
        f"policy presets that fit this tokenizer: {', '.join(pols) or 'none'}"
    )


def cmd_train_tokenizer(args) -> int:
    return _run(args, "tokenizer", lambda last: f", loss {last['total']:.4f}", "chunks")


def cmd_train_policy(args) -> int:
    return _run(args, "policy", lambda last: f", loss {last['total']:.4f}, token acc {last['acc_all']:.3f}", "frames")


def add_set_arguments(p, where: str = "the preset") -> None:
    """`--set KEY=VALUE` (repeatable) and `--print-config`."""
    p.add_argument(
        "--set",
        action="append",
        dest="overrides",
        metavar="KEY=VALUE",
        help=f"set any field of {where} by its dotted path, e.g. --set optim.lr=1e-4 --set "
        "data.shuffle=false --set policy.scales=1,2,4 (repeatable; after the flags above; "
        "--print-config lists the fields)",
    )


def _common(p):
    from mint_jax.train.distributed import add_arguments

    add_arguments(p)
    p.add_argument(
        "--workdir", help="run folder: checkpoints, config, logs, eval (required, except with --print-config)"
    )
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in WORKDIR")
    mode.add_argument("--overwrite", action="store_true", help="delete WORKDIR's old run and start over")
    p.add_argument("--steps", type=int, help="total training steps (default: the preset's)")
    p.add_argument(
        "--dataset",
        action="append",
        metavar="DIR",
        help="train on this RLDS dataset instead of the preset's (repeat for a mixture)",
    )
    p.add_argument("--data-root", metavar="DIR", help="root of the preset's dataset paths (default $MINT_DATA)")
    p.add_argument("--batch-size", type=int, help="global batch size (default: the preset's; = --set data.batch_size)")
    p.add_argument(
        "--data-streams",
        type=int,
        metavar="S",
        help="data sub-streams (fixed S: the same batches for "
        "any process count dividing S; default one per process; = --set data.streams)",
    )
    p.add_argument("--seed", type=int, help="init / dropout / data seed (default: the preset's)")
    p.add_argument("--checkpoint-every", type=int, metavar="K", help="save every K steps (and at the end)")
    p.add_argument("--log-every", type=int, metavar="K", help="log every K steps")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (log lines only)")
    p.add_argument(
        "--wandb",
        choices=("off", "offline", "online"),
        help="also log to Weights & Biases "
        "(default $MINT_WANDB or off; needs `pip install wandb`; offline runs sync later)",
    )


def _config_arguments(p):
    add_set_arguments(p)
    p.add_argument(
        "--print-config",
        action="store_true",
        help="print the effective config (the preset after every flag and --set) as JSON and exit",
    )


def register(sub) -> None:
    """Add `mint train` subcommands to the argparse subparsers `sub`."""
    p = sub.add_parser("tokenizer", help="train an SDAT action tokenizer from a preset")
    p.add_argument("--config", required=True, help="preset name (configs/tokenizer.py), e.g. sdat_libero")
    _common(p)
    p.add_argument(
        "--norm-stats",
        metavar="FILE",
        help="norm_stats.json for all datasets (default: the preset's, or computed at start)",
    )
    p.add_argument(
        "--recipe",
        choices=("paper", "reference", "custom"),
        help="optimizer/codebook recipe (default: the preset's; see configs/tokenizer.py)",
    )
    p.add_argument(
        "--codebook-mode",
        choices=("reference", "paper"),
        help="codebook learning: by gradient (reference) or EMA (paper); default: the recipe's",
    )
    p.add_argument("--eval-chunks", type=int, metavar="N", help="chunks evaluated after training (0: skip)")
    _config_arguments(p)
    p.set_defaults(func=cmd_train_tokenizer)

    p = sub.add_parser("policy", help="train a MINT next-scale policy on SDAT tokens from a preset")
    p.add_argument("--config", required=True, help="preset name (configs/policy.py), e.g. mint30m_libero")
    p.add_argument(
        "--tokenizer", metavar="CKPT", help="frozen SDAT checkpoint or tokenizer workdir (default: the preset's)"
    )
    _common(p)
    p.add_argument(
        "--init-from",
        metavar="CKPT[@STEP]",
        help="fine-tune: start from this MINT policy checkpoint's EMA parameters (a `mint train policy` workdir "
        "or checkpoint folder; latest step unless @STEP; same architecture; fresh optimizer state); its frozen "
        "tokenizer too unless --tokenizer is given",
    )
    p.add_argument(
        "--norm-stats",
        metavar="FILE",
        help="norm_stats.json for all datasets (default: the preset's, the tokenizer's when it was trained on "
        "the same datasets, else computed at start over this run's data)",
    )
    p.add_argument("--eval-every", type=int, metavar="K", help="held-batch greedy evaluation every K steps")
    g = p.add_argument_group("MINT-4B (presets mint4b_*)")
    g.add_argument(
        "--init-from-openpi",
        metavar="DIR",
        help="π0.5 / π0 openpi checkpoint (released `<dir>/params` "
        "or training `<step>/params`) for SigLIP + the PaliGemma LLM",
    )
    g.add_argument("--no-openpi-init", action="store_true", help="random backbone (ignore the preset's checkpoint)")
    g.add_argument(
        "--expert-from-openpi",
        action="store_true",
        help="also initialise the action expert from the checkpoint (π0.5's adaRMS expert)",
    )
    p.add_argument(
        "--fsdp",
        type=int,
        metavar="N",
        help="shard params + optimizer state over groups of N devices "
        "(-1: one host's devices; 1: data parallel, replicated state); default: the preset's",
    )
    g.add_argument(
        "--freeze",
        choices=("none", "vision", "backbone"),
        help="freeze SigLIP ('vision') or SigLIP + the PaliGemma LLM ('backbone')",
    )
    _config_arguments(p)
    p.set_defaults(func=cmd_train_policy)
