"""`mint convert openpi`: a π0.5 / π0 openpi checkpoint -> a MINT-4B init checkpoint.

    mint convert openpi --checkpoint gs-mirror/pi05_base --out ckpts/mint4b_init [--config mint4b_libero]
                        [--expert-from-checkpoint] [--overwrite] [--set policy.KEY=VALUE ...]

SigLIP and the PaliGemma LLM are copied bit for bit (the action expert too with
--expert-from-checkpoint, which gives the expert π0.5's adaRMS norms); MINT's heads and, by default, the
expert are freshly initialised. The output is in openpi's released layout, so
`mint train policy --init-from-openpi OUT` reads it like the original.
"""

from __future__ import annotations

from mint_jax.commands.train import add_set_arguments


def cmd_convert_openpi(args) -> int:
    from mint_jax.configs.policy import get_preset
    from mint_jax.overrides import Override, apply

    over = [Override.typed("policy.expert_adarms", True, "--expert-from-checkpoint")] * args.expert_from_checkpoint
    pcfg = apply(get_preset(args.config), over + [Override.parse(a) for a in args.overrides or ()]).policy
    if pcfg.backbone != "paligemma":
        from mint_jax.errors import ConfigError

        raise ConfigError(f"--config {args.config} is not a MINT-4B preset (backbone '{pcfg.backbone}')")
    from mint_jax.policy.weights import convert_openpi

    r = convert_openpi(
        args.checkpoint, args.out, pcfg, expert=args.expert_from_checkpoint, seed=args.seed, overwrite=args.overwrite
    )
    print(
        f"wrote {r['out']}: {r['params']:,} parameters, {r['params_from_checkpoint']:,} copied from "
        f"{r['source']['checkpoint']}"
    )
    return 0


def register_convert(sub) -> None:
    p = sub.add_parser("openpi", help="π0.5 / π0 openpi checkpoint -> MINT-4B init checkpoint")
    p.add_argument(
        "--checkpoint",
        required=True,
        help="openpi checkpoint: released `<dir>` or training `<step>` folder (either holds `params/`)",
    )
    p.add_argument("--out", required=True, help="output folder (openpi's released layout + mint_config.json)")
    p.add_argument(
        "--config",
        default="mint4b_libero",
        help="MINT-4B policy preset whose architecture to build "
        "(mint4b_libero, mint4b_bridge, mint4b_dummy for the tiny fixture)",
    )
    p.add_argument(
        "--expert-from-checkpoint",
        action="store_true",
        help="copy π0.5's action expert as well (= --set policy.expert_adarms=true)",
    )
    add_set_arguments(p, "the preset (its policy.* fields shape the checkpoint)")
    p.add_argument("--seed", type=int, default=0, help="init seed of the fresh leaves")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.set_defaults(func=cmd_convert_openpi)
