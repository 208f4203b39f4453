"""`mint convert sdat-torch` and `mint tokenizer encode|decode`.

    mint convert sdat-torch --checkpoint DIR|hf://huangrm/MINT-tokenizer-libero --out CKPT_DIR [--allow-pickle]
    mint convert sdat-torch --state-dict SD.npz|.safetensors --config CFG.yaml|.json --out CKPT_DIR
        [--gripper canonical|release]  (interop/sdat_release.py: the release's -1/+1 gripper, mapped or kept)
    mint tokenizer encode --checkpoint CKPT_DIR --actions IN.npy --out OUT.npz
        -> idx_s1 ... idx_sK  int32 (B, n_k)
    mint tokenizer decode --checkpoint CKPT_DIR --tokens IN.npz --out OUT.npz
        -> actions (B, H, D) (grippers as the checkpoint's gripper values: -1/+1 for converted
           reference checkpoints), xhat_s1 ... xhat_sK (continuous dims of each partial reconstruction)
    mint tokenizer analyze --checkpoint CKPT_DIR --dataset DEMOS_DIR --out DIR [--max-chunks N]
        -> DIR/s1_analysis.json (NMI of s1 with the expert's phase / task, chance levels; tokenizer/intent_analysis.py)
           and DIR/s1_latents.png (the scale-1 latents' principal components by phase and by s1 id)

Outputs are written atomically (a temporary file renamed into place): a failed run leaves nothing.
"""

from __future__ import annotations

import io
import pathlib

import numpy as np

from mint_jax.errors import MintError


class CommandError(MintError):
    pass


def _atomic_savez(path, **arrays) -> pathlib.Path:
    from mint_jax.files import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, **arrays)
    p = pathlib.Path(path)
    if p.suffix != ".npz":
        raise CommandError(f"{p}: output must be a .npz file")
    atomic_write_bytes(p, buf.getvalue())
    return p


def _batches(n: int, size: int):
    for i in range(0, n, size):
        yield slice(i, min(n, i + size))


def cmd_convert_sdat_torch(args) -> int:
    import jax

    from mint_jax.interop import sdat_release, sdat_torch
    from mint_jax.tokenizer.checkpoint import save_tokenizer

    if args.checkpoint and (args.state_dict or args.config):
        raise CommandError("pass --checkpoint (a released folder) or --state-dict with --config, not both")
    if args.checkpoint:
        cfg, info, sd = sdat_release.read_release(args.checkpoint, allow_pickle=args.allow_pickle)
    elif args.state_dict and args.config:
        cfg, info = sdat_torch.read_config(args.config)
        sd = sdat_release.strip_prefixes(
            sdat_torch.load_state_dict(args.state_dict, allow_pickle=args.allow_pickle), args.state_dict
        )
        info = {**info, "config": str(pathlib.Path(args.config).resolve()), "weights": str(args.state_dict)}
    else:
        raise CommandError("pass --checkpoint DIR|hf://OWNER/NAME, or --state-dict and --config")
    params = sdat_torch.convert_state_dict(sd, cfg)  # all checks happen before anything is written
    if args.gripper == "canonical":
        params, cfg = sdat_release.canonical_gripper(params, cfg)
    out = save_tokenizer(
        args.out,
        params,
        cfg,
        overwrite=args.overwrite,
        source={
            "kind": "sdat-torch",
            "state_dict": str(pathlib.Path(info["weights"]).resolve()),
            "config": info["config"],
            "gripper": args.gripper,
            "action_norm_mode": info.get("action_norm_mode"),
        },
    )
    n = sum(int(np.prod(np.shape(x))) for x in jax.tree_util.tree_leaves(params))
    grip = (
        "canonical gripper (1 = open, 0 = closed; the release's classes swapped)"
        if args.gripper == "canonical"
        else "the release's gripper (-1 = open, +1 = close)"
    )
    print(
        f"wrote {out}: SDAT H={cfg.horizon} D={cfg.action_dim} scales {list(cfg.scales)} "
        f"codebook {cfg.codebook_size}x{cfg.code_dim}, {n:,} parameters; {grip}"
    )
    if info.get("action_norm_mode") not in (None, "none"):
        print(f"mint: the release normalised actions with '{info['action_norm_mode']}' (not recorded in its files)")
    elif info.get("action_norm_mode") == "none":
        print(
            "mint: the release's tokenizer saw raw (unnormalised) actions (action_norm_mode none); mint's runs "
            "normalise actions unless --set data.normalization=none"
        )
    return 0


def _load_actions(path) -> np.ndarray:
    p = pathlib.Path(path)
    if not p.is_file():
        raise CommandError(f"{p}: no such file")
    try:
        if p.suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                if "actions" not in z.files:
                    raise CommandError(f"{p}: no 'actions' array (has {z.files})")
                return np.asarray(z["actions"])
        return np.load(p, allow_pickle=False)
    except ValueError as e:
        raise CommandError(f"{p}: not a numpy array file ({e})") from None


def cmd_encode(args) -> int:
    from mint_jax.tokenizer.api import Tokenizer, TokenizerInputError

    tok = Tokenizer.load(args.checkpoint)
    try:
        a = tok.check_actions(_load_actions(args.actions), name=str(args.actions))
    except TokenizerInputError as e:
        raise CommandError(str(e)) from None
    parts = [[] for _ in tok.cfg.scales]
    for sl in _batches(len(a), args.batch_size):
        for k, idx in enumerate(tok.encode(a[sl])):
            parts[k].append(np.asarray(idx, np.int32))
    out = {f"idx_s{k + 1}": np.concatenate(p) for k, p in enumerate(parts)}
    _atomic_savez(args.out, **out)
    print(f"wrote {args.out}: {len(a)} chunks -> " + ", ".join(f"{k} {v.shape}" for k, v in out.items()))
    return 0


def cmd_analyze(args) -> int:
    import json

    from mint_jax.files import atomic_write_text
    from mint_jax.sim.tasks import PHASES
    from mint_jax.tokenizer import intent_analysis as ia
    from mint_jax.tokenizer.api import Tokenizer

    if args.max_chunks is not None and args.max_chunks < 1:
        raise CommandError(f"--max-chunks must be >= 1, got {args.max_chunks}")
    if len(args.dataset) != 1:
        raise CommandError(f"mint tokenizer analyze takes one --dataset, got {len(args.dataset)}: {args.dataset}")
    (dataset,) = args.dataset  # `mint` passes --dataset as a list
    tok = Tokenizer.load(args.checkpoint)
    res = ia.analyze(tok, dataset, max_chunks=args.max_chunks)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = {k: v for k, v in res.items() if not k.startswith("_")}
    summary |= {"checkpoint": str(args.checkpoint), "dataset": str(dataset), "phases": list(PHASES)}
    atomic_write_text(out / "s1_analysis.json", json.dumps(summary, indent=2))
    ia.plot_latents(out / "s1_latents.png", res, PHASES, title=f"s1 of {args.checkpoint} on {res['chunks']} chunks")
    n, c = res["nmi"], res["chance"]
    print(
        f"mint: s1 over {res['chunks']} chunks ({res['codes_used']} codes): NMI with the phase {n['phase']:.3f} "
        f"(chance {c['phase']:.3f}), the task {n['task']:.3f} ({c['task']:.3f}), task x phase {n['task_phase']:.3f} "
        f"({c['task_phase']:.3f}) -> {out}"
    )
    return 0


def cmd_decode(args) -> int:
    from mint_jax.tokenizer.api import (
        Tokenizer,
        TokenizerInputError,
        continuous_part,
        raw_to_actions,
    )

    tok = Tokenizer.load(args.checkpoint)
    p = pathlib.Path(args.tokens)
    if not p.is_file():
        raise CommandError(f"{p}: no such file")
    with np.load(p, allow_pickle=False) as z:
        missing = [f"idx_s{k + 1}" for k in range(tok.cfg.num_scales) if f"idx_s{k + 1}" not in z.files]
        if missing:
            raise CommandError(
                f"{p}: missing {missing} (has {z.files}); this tokenizer has "
                f"{tok.cfg.num_scales} scales {list(tok.cfg.scales)}"
            )
        idx = [np.asarray(z[f"idx_s{k + 1}"]) for k in range(tok.cfg.num_scales)]
    try:
        idx = tok.check_indices(idx, name=str(p))
    except TokenizerInputError as e:
        raise CommandError(str(e)) from None
    acts, xh = [], [[] for _ in idx]
    for sl in _batches(len(idx[0]), args.batch_size):
        parts = tok.partials_raw([i[sl] for i in idx])
        acts.append(np.asarray(raw_to_actions(tok.cfg, parts[-1])))
        for k, x in enumerate(parts):
            xh[k].append(np.asarray(continuous_part(tok.cfg, x)))
    out = {"actions": np.concatenate(acts)}
    out.update({f"xhat_s{k + 1}": np.concatenate(x) for k, x in enumerate(xh)})
    _atomic_savez(args.out, **out)
    print(f"wrote {args.out}: actions {out['actions'].shape} + {len(xh)} partial reconstructions")
    return 0


def register_convert(sub) -> None:
    p = sub.add_parser("sdat-torch", help="MINT's released PyTorch SDAT -> a mint tokenizer checkpoint")
    p.add_argument(
        "--checkpoint",
        default=None,
        help="the release's tokenizer folder or hf://OWNER/NAME (config.yaml + model.safetensors, or a .pth)",
    )
    p.add_argument("--state-dict", default=None, help="state_dict as .npz or .safetensors (.pth with --allow-pickle)")
    p.add_argument("--config", default=None, help="the release's train.yaml / config.yaml, or a JSON of its arguments")
    p.add_argument(
        "--gripper",
        default="canonical",
        choices=("canonical", "release"),
        help="canonical (default): read and write mint's gripper (1 = open, 0 = closed); release: keep its -1/+1",
    )
    p.add_argument("--out", required=True, help="output checkpoint directory")
    p.add_argument("--allow-pickle", action="store_true", help="allow reading torch pickle files (runs code!)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output directory")
    p.set_defaults(func=cmd_convert_sdat_torch)


def register_tokenizer(sub) -> None:
    p = sub.add_parser("encode", help="action chunks (B, H, D) -> token indices per scale")
    p.add_argument("--checkpoint", required=True, help="tokenizer checkpoint dir (or training workdir)")
    p.add_argument("--actions", required=True, help=".npy (B, H, D) or .npz with 'actions'")
    p.add_argument("--out", required=True, help="output .npz with idx_s1 ... idx_sK")
    p.add_argument("--batch-size", type=int, default=4096)
    p.set_defaults(func=cmd_encode)

    p = sub.add_parser("decode", help="token indices -> actions and partial reconstructions")
    p.add_argument("--checkpoint", required=True, help="tokenizer checkpoint dir (or training workdir)")
    p.add_argument("--tokens", required=True, help=".npz with idx_s1 ... idx_sK")
    p.add_argument("--out", required=True, help="output .npz with actions and xhat_s1 ... xhat_sK")
    p.add_argument("--batch-size", type=int, default=4096)
    p.set_defaults(func=cmd_decode)

    p = sub.add_parser("analyze", help="what the intent token encodes: s1 vs the expert's phase labels (NMI, PCA plot)")
    p.add_argument("--checkpoint", required=True, help="tokenizer checkpoint dir (or training workdir)")
    p.add_argument("--dataset", required=True, help="RLDS demonstrations with steps/phase (`mint sim demos`)")
    p.add_argument("--out", required=True, help="output folder: s1_analysis.json, s1_latents.png")
    p.add_argument("--max-chunks", type=int, default=None, help="the first N chunks in file order (default: all)")
    p.set_defaults(func=cmd_analyze)
