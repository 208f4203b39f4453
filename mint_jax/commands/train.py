"""`mint train ...` subcommands.

    mint train tokenizer --config NAME --workdir DIR [--steps N] [--resume | --overwrite]
                         [--dataset DIR ...] [--norm-stats FILE] [--data-root DIR] [--recipe R]
                         [--codebook-mode {reference,paper}]
                         [--batch-size B] [--seed S] [--checkpoint-every K] [--log-every K]
                         [--eval-chunks N] [--no-progress] [--wandb {off,offline,online}]

    mint train policy --config NAME --workdir DIR [--tokenizer CKPT] [--steps N] [--resume | --overwrite]
                      [--dataset DIR ...] [--data-root DIR] [--batch-size B] [--seed S]
                      [--checkpoint-every K] [--log-every K] [--eval-every K] [--no-progress]
                      [--wandb {off,offline,online}] [--fsdp N] [--init-from-openpi DIR] [--freeze WHAT]

Tokenizer presets are in `configs/tokenizer.py` (`sdat_libero`, `sdat_calvin`, `sdat_metaworld`,
`sdat_bridge`, `sdat_dummy`); policy presets in `configs/policy.py` (`mint30m_libero`,
`mint30m_zero_libero`, `mint30m_sim`, `mint30m_dummy`, `mint30m_zero_dummy`, `mint30m_sim_dummy`).
"""

from __future__ import annotations


def _overrides(args, cfg, keys) -> dict:
    """The flags given on the command line, as `cfg.replace` keywords (`--batch-size` into `data`)."""
    from mint_jax.errors import ConfigError

    over = {k: getattr(args, k) for k in keys if getattr(args, k) is not None}
    if args.batch_size is not None:
        if args.batch_size < 1:
            raise ConfigError(f"--batch-size must be >= 1, got {args.batch_size}")
        over["data"] = cfg.data.replace(batch_size=args.batch_size)
    if getattr(args, "data_streams", None) is not None:
        over["data"] = over.get("data", cfg.data).replace(streams=args.data_streams)
    return over


def _tokenizer_config(args):
    from mint_jax.configs.tokenizer import get_preset

    cfg = get_preset(args.config, data_root=args.data_root, recipe=args.recipe)
    if args.dataset:
        cfg = cfg.with_datasets(args.dataset)
    if args.norm_stats:
        cfg = cfg.with_norm_stats(args.norm_stats)
    over = _overrides(args, cfg, ("steps", "seed", "checkpoint_every", "log_every", "eval_chunks"))
    if args.codebook_mode is not None:
        import dataclasses

        over["sdat"] = dataclasses.replace(cfg.sdat, codebook_mode=args.codebook_mode)
    return cfg.replace(**over) if over else cfg


def cmd_train_tokenizer(args) -> int:
    from mint_jax.train.distributed import initialize_from_args
    from mint_jax.train.tokenizer import train

    initialize_from_args(args)
    cfg = _tokenizer_config(args)
    s = train(cfg, args.workdir, resume=args.resume, overwrite=args.overwrite, progress=not args.no_progress,
              wandb=args.wandb)
    if s["trained_steps"]:
        last = s.get("last") or {}
        tput = s.get("chunks_per_s")
        print(f"mint: trained {cfg.name} steps {s['start_step']}..{s['step']} in {s['seconds']:.1f}s"
              + (f", loss {last['total']:.4f}" if "total" in last else "")
              + (f", {tput:,.0f} chunks/s (after the first step)" if tput else "")
              + f"; checkpoint {s['checkpoint']}")
    return 0


def _policy_config(args):
    from mint_jax.configs.policy import get_preset

    cfg = get_preset(args.config, data_root=args.data_root)
    if args.dataset:
        cfg = cfg.with_datasets(args.dataset)
    over = _overrides(args, cfg, ("steps", "seed", "checkpoint_every", "log_every", "eval_every"))
    cfg = cfg.replace(**over) if over else cfg
    if getattr(args, "init_from_openpi", None):
        cfg = cfg.replace(init_from_openpi=args.init_from_openpi)
    if getattr(args, "no_openpi_init", False):
        cfg = cfg.replace(init_from_openpi=None, expert_from_openpi=False)
    if getattr(args, "expert_from_openpi", False):
        pol = cfg.policy if cfg.policy.expert_adarms else cfg.policy.replace(expert_adarms=True)
        cfg = cfg.replace(policy=pol, expert_from_openpi=True)
    if getattr(args, "fsdp", None) is not None:
        cfg = cfg.replace(fsdp=args.fsdp)
    if getattr(args, "freeze", None):
        cfg = cfg.replace(policy=cfg.policy.replace(freeze=args.freeze))
    return cfg


def cmd_train_policy(args) -> int:
    from mint_jax.train.distributed import initialize_from_args
    from mint_jax.train.policy import train

    initialize_from_args(args)
    cfg = _policy_config(args)
    s = train(cfg, args.workdir, tokenizer=args.tokenizer, resume=args.resume, overwrite=args.overwrite,
              progress=not args.no_progress, wandb=args.wandb)
    if s["trained_steps"]:
        last = s.get("last") or {}
        tput = s.get("frames_per_s")
        print(f"mint: trained {cfg.name} steps {s['start_step']}..{s['step']} in {s['seconds']:.1f}s"
              + (f", loss {last['total']:.4f}, token acc {last['acc_all']:.3f}" if "total" in last else "")
              + (f", {tput:,.0f} frames/s (after the first step)" if tput else "")
              + f"; checkpoint {s['checkpoint']}")
    return 0


def _common(p):
    from mint_jax.train.distributed import add_arguments

    add_arguments(p)
    p.add_argument("--workdir", required=True, help="run folder: checkpoints, config, logs, eval")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in WORKDIR")
    mode.add_argument("--overwrite", action="store_true", help="delete WORKDIR's old run and start over")
    p.add_argument("--steps", type=int, help="total training steps (default: the preset's)")
    p.add_argument("--dataset", action="append", metavar="DIR",
                   help="train on this RLDS dataset instead of the preset's (repeat for a mixture)")
    p.add_argument("--data-root", metavar="DIR", help="root of the preset's dataset paths (default $MINT_DATA)")
    p.add_argument("--batch-size", type=int, help="global batch size (default: the preset's)")
    p.add_argument("--data-streams", type=int, metavar="S", help="data sub-streams (fixed S: the same batches for "
                   "any process count dividing S; default one per process)")
    p.add_argument("--seed", type=int, help="init / dropout / data seed (default: the preset's)")
    p.add_argument("--checkpoint-every", type=int, metavar="K", help="save every K steps (and at the end)")
    p.add_argument("--log-every", type=int, metavar="K", help="log every K steps")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (log lines only)")
    p.add_argument("--wandb", choices=("off", "offline", "online"), help="also log to Weights & Biases "
                   "(default $MINT_WANDB or off; needs `pip install wandb`; offline runs sync later)")


def register(sub) -> None:
    """Add `mint train` subcommands to the argparse subparsers `sub`."""
    p = sub.add_parser("tokenizer", help="train an SDAT action tokenizer from a preset")
    p.add_argument("--config", required=True, help="preset name (configs/tokenizer.py), e.g. sdat_libero")
    _common(p)
    p.add_argument("--norm-stats", metavar="FILE", help="norm_stats.json for all datasets (default: the "
                   "preset's, or computed at start)")
    p.add_argument("--recipe", choices=("paper", "reference", "custom"),
                   help="optimizer/codebook recipe (default: the preset's; see configs/tokenizer.py)")
    p.add_argument("--codebook-mode", choices=("reference", "paper"),
                   help="codebook learning: by gradient (reference) or EMA (paper); default: the recipe's")
    p.add_argument("--eval-chunks", type=int, metavar="N", help="chunks evaluated after training (0: skip)")
    p.set_defaults(func=cmd_train_tokenizer)

    p = sub.add_parser("policy", help="train a MINT next-scale policy on SDAT tokens from a preset")
    p.add_argument("--config", required=True, help="preset name (configs/policy.py), e.g. mint30m_libero")
    p.add_argument("--tokenizer", metavar="CKPT", help="frozen SDAT checkpoint or tokenizer workdir "
                   "(default: the preset's)")
    _common(p)
    p.add_argument("--eval-every", type=int, metavar="K", help="held-batch greedy evaluation every K steps")
    g = p.add_argument_group("MINT-4B (presets mint4b_*)")
    g.add_argument("--init-from-openpi", metavar="DIR", help="π0.5 / π0 openpi checkpoint (released `<dir>/params` "
                   "or training `<step>/params`) for SigLIP + the PaliGemma LLM")
    g.add_argument("--no-openpi-init", action="store_true", help="random backbone (ignore the preset's checkpoint)")
    g.add_argument("--expert-from-openpi", action="store_true",
                   help="also initialise the action expert from the checkpoint (π0.5's adaRMS expert)")
    p.add_argument("--fsdp", type=int, metavar="N", help="shard params + optimizer state over groups of N devices "
                   "(-1: one host's devices; 1: data parallel, replicated state); default: the preset's")
    g.add_argument("--freeze", choices=("none", "vision", "backbone"),
                   help="freeze SigLIP ('vision') or SigLIP + the PaliGemma LLM ('backbone')")
    p.set_defaults(func=cmd_train_policy)
