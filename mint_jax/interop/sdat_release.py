"""The authors' released SDAT tokenizer as they publish it: a folder (or Hugging Face repo, e.g.
`hf://huangrm/MINT-tokenizer-libero`) with the training config and the weights, read as they are.

    cfg, info = read_config("SDAT/configs/train.yaml")        # the release's hydra yaml (or our JSON forms)
    cfg, info, sd = read_release(folder, allow_pickle=False)  # config + state dict of a released folder
    params, cfg = canonical_gripper(convert_state_dict(sd, cfg), cfg)

What the release's own loader accepts (RenMing-Huang/MINT, `lerobot_policy_mint`: `load_vqvae_weights`), and so
this one: a folder's `config.yaml` beside the weights; the weights as `model.safetensors` (the Hub file) or a
torch `.pth` (a pickle: only with `allow_pickle`); the state dict nested as `trainer.vae_wo_ddp`,
`model_state_dict` or `state_dict`, its keys possibly prefixed `model.multi_scale_vqvae.`, `multi_scale_vqvae.` or
`model.` (stripped). The yaml is flat: the model's constructor arguments (`codebook_size`, `codebook_dim`, `ch`,
`ch_mult`, `dropout`, `patchwise`, `beta`, `znorm`, `quant_conv_ks`, `quant_resi`, `share_quant_resi`,
`patch_nums`, `vae_init`, `vocab_init`), `horizon`, `action_dim`, and training settings (optimizer, epochs, ...)
that do not change the model.

Conventions, mapped explicitly:
* Gripper. The release trains on LIBERO's raw gripper, -1 = open / +1 = close: its gripper class 0 is open (value
  <= 0), class 1 closed, decoded as -1 / +1. mint's data is canonical, g in [0, 1] with 1 = open (data/standardize.py).
  `canonical_gripper` swaps the two classes in the weights (the rows of the gripper embedding, the two logits of
  its head; exact) and sets the layout to threshold 0.5, values (0, 1): the converted tokenizer then reads and
  writes canonical grippers and gives the release's tokens for the same motion. `--gripper release` keeps -1 / +1
  (for the release's own data).
* Normalisation. The yaml's `action_norm_mode` (`none` in the released LIBERO config: the tokenizer saw raw LIBERO
  actions) is recorded in the checkpoint (`source.action_norm_mode`); a policy trained on this tokenizer should feed
  it actions in that form. mint's runs normalise actions by default, so the converter says so when it writes one.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from mint_jax import hub
from mint_jax.interop.sdat_torch import ConversionError, load_state_dict, read_config
from mint_jax.tokenizer.config import ActionLayout, SDATConfig

PREFIXES = ("model.multi_scale_vqvae.", "multi_scale_vqvae.", "model.")
CONFIG_NAMES = ("config.yaml", "config.yml", "train.yaml", "config.json")
GRIPPER_MODES = ("canonical", "release")


def strip_prefixes(sd: dict, where: str) -> dict[str, np.ndarray]:
    """The state dict's keys without the release's prefixes (`model.multi_scale_vqvae.`, ...)."""
    out = {}
    for k, v in sd.items():
        for pre in PREFIXES:
            if k.startswith(pre):
                k = k[len(pre) :]
                break
        out[k] = np.asarray(v)
    if not out:
        raise ConversionError(f"{where}: no arrays in the checkpoint")
    return out


def release_files(folder) -> tuple[pathlib.Path, pathlib.Path]:
    """(config, weights) in a released tokenizer folder: `config.yaml` (or train.yaml / config.json), and
    `model.safetensors` (else the one `.safetensors`, else the newest `.pth`, the release's own rule)."""
    d = pathlib.Path(hub.resolve(str(folder))).expanduser()
    if not d.is_dir():
        raise ConversionError(f"{d}: no such tokenizer folder")
    configs = [d / n for n in CONFIG_NAMES if (d / n).is_file()]
    if not configs:
        raise ConversionError(f"{d}: no tokenizer config ({' / '.join(CONFIG_NAMES)}) in the folder")
    weights = [d / "model.safetensors"] if (d / "model.safetensors").is_file() else sorted(d.rglob("*.safetensors"))
    if not weights:
        weights = sorted(d.rglob("*.pth"), key=lambda f: f.stat().st_mtime, reverse=True)
    if not weights:
        raise ConversionError(f"{d}: no weights (model.safetensors, *.safetensors or *.pth) in the folder")
    if len(weights) > 1 and weights[0].suffix == ".safetensors":
        raise ConversionError(f"{d}: several .safetensors files ({[w.name for w in weights]}); pass --state-dict")
    return configs[0], weights[0]


def read_release(folder, *, allow_pickle: bool = False) -> tuple[SDATConfig, dict, dict[str, np.ndarray]]:
    """(config, info, state dict) of a released tokenizer folder or `hf://` repo; info adds the files read."""
    config, weights = release_files(folder)
    cfg, info = read_config(config)
    sd = strip_prefixes(load_state_dict(weights, allow_pickle=allow_pickle), str(weights))
    return cfg, {**info, "config": str(config), "weights": str(weights)}, sd


def canonical_gripper(params: dict, cfg: SDATConfig) -> tuple[dict, SDATConfig]:
    """Release weights (gripper class 0 = open at -1, class 1 = closed at +1) -> weights and config that read and write
    mint's canonical gripper (class 1 = open at 1.0, class 0 = closed at 0.0): each gripper's embedding rows and
    head logits swapped; nothing else changes."""
    if not cfg.patchwise or not cfg.layout.grippers:
        return params, cfg  # no gripper branch: the gripper is a plain continuous dim
    if tuple(cfg.layout.gripper_values) != (-1.0, 1.0):
        raise ConversionError(f"the tokenizer's grippers are {cfg.layout.gripper_values}, not the release's (-1, 1)")
    pe, pp = dict(params["patchwise_embed"]), dict(params["patchwise_proj"])
    g = len(cfg.layout.grippers)
    for name in ["grip"] if g == 1 else [f"grip{i}" for i in range(g)]:
        emb = pe[f"{name}_embed"]
        pe[f"{name}_embed"] = {**emb, "embedding": np.asarray(emb["embedding"])[::-1].copy()}
        head = pp[f"{name}_head_3"]
        pp[f"{name}_head_3"] = {
            "kernel": np.asarray(head["kernel"])[:, ::-1].copy(),
            "bias": np.asarray(head["bias"])[::-1].copy(),
        }
    lay = cfg.layout
    layout = ActionLayout(lay.groups, lay.grippers, gripper_threshold=0.5, gripper_values=(0.0, 1.0))
    return {**params, "patchwise_embed": pe, "patchwise_proj": pp}, dataclasses.replace(cfg, layout=layout)
