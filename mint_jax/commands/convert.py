"""`mint convert openpi`: a π0.5 / π0 openpi checkpoint -> a MINT-4B init checkpoint;
`mint convert mint-lerobot`: the authors' released MINT-4B (a LeRobot policy) -> a MINT policy checkpoint.

    mint convert openpi --checkpoint gs-mirror/pi05_base --out ckpts/mint4b_init [--config mint4b_libero]
                        [--expert-from-checkpoint] [--overwrite] [--set policy.KEY=VALUE ...]
    mint convert mint-lerobot --checkpoint DIR|hf://huangrm/MINT-libero-130 --out CKPT
                        [--tokenizer DIR|hf://huangrm/MINT-tokenizer-libero-130] [--text-tokenizer SP.model]
                        [--max-text-len N] [--gripper canonical|release] [--allow-pickle] [--overwrite]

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


def cmd_convert_mint_lerobot(args) -> int:
    from mint_jax.policy.weights import convert_mint_lerobot

    r = convert_mint_lerobot(
        args.checkpoint,
        args.out,
        tokenizer=args.tokenizer,
        text_tokenizer=args.text_tokenizer,
        max_text_len=args.max_text_len,
        gripper=args.gripper,
        allow_pickle=args.allow_pickle,
        overwrite=args.overwrite,
    )
    pcfg, scfg, src = r["policy_config"], r["sdat_config"], r["source"]
    cams = ", ".join(f"{k} -> {v}" for k, v in src["cameras"].items())
    print(
        f"wrote {r['out']}: MINT-4B ({pcfg.paligemma}, expert {pcfg.expert}) {r['params']:,} parameters + SDAT "
        f"H={scfg.horizon} scales {list(scfg.scales)} codebook {scfg.codebook_size}x{scfg.code_dim}; cameras {cams}"
    )
    grip = "mint's canonical gripper (1 = open, 0 = closed)" if args.gripper == "canonical" else "the release's -1/+1"
    stats = "quantile statistics from the release" if r["stats"] else "no statistics in the folder (identity)"
    print(
        f"mint: {grip}; {stats}; serve it as released (greedy, MINT-4B's intent ensemble, the defaults): "
        f"`mint serve --checkpoint {r['out']} --replan-every {src['n_action_steps']}`"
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

    p = sub.add_parser(
        "mint-lerobot", help="the authors' released MINT-4B (LeRobot policy) -> a MINT policy checkpoint"
    )
    p.add_argument(
        "--checkpoint",
        required=True,
        help="the release's policy folder (config.json + model.safetensors) or hf://OWNER/NAME",
    )
    p.add_argument("--out", required=True, help="output checkpoint folder (`mint serve` / `mint eval` --checkpoint)")
    p.add_argument(
        "--tokenizer",
        default=None,
        help="the release's tokenizer folder or hf:// repo (its config.yaml holds the SDAT's scales and codebook, "
        "which the policy's config.json lacks); default: a config.yaml in --checkpoint",
    )
    p.add_argument(
        "--text-tokenizer",
        default=None,
        help="PaliGemma's SentencePiece tokenizer.model (needed at full size; without it prompts are bytes)",
    )
    p.add_argument(
        "--max-text-len",
        type=int,
        default=None,
        help="prompt tokens the context holds (default: the release's tokenizer_max_length; any length is valid: "
        "RoPE positions, no learned position table)",
    )
    p.add_argument(
        "--gripper",
        choices=("canonical", "release"),
        default="canonical",
        help="canonical: map the release's -1 open / +1 closed onto mint's 1 / 0 (default); release: keep -1/+1",
    )
    p.add_argument("--allow-pickle", action="store_true", help="read torch .pth/.bin weights (unpickling runs code)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.set_defaults(func=cmd_convert_mint_lerobot)
