"""MINT's released PyTorch SDAT (RenMing-Huang/MINT, `SDAT/model`) -> mint_jax parameters.

Mechanical, for any member of the reference model family: build our `SDAT` from the reference
constructor arguments (`SDATConfig.reference`), then fill every leaf of its parameter tree from the
torch key that names it. Torch names map to ours by folding `.<i>` into `_<i>` (except the literal
`mid.block_1` / `mid.attn_1`), `weight` -> kernel / scale / embedding; kernels transpose:

    Conv1d           (O, I/g, K)  -> (K, I/g, O)
    ConvTranspose1d  (I, O, K)    -> (K, O, I)
    Linear           (O, I)       -> (I, O)

State dicts are read from `.npz` (a saved `{key: tensor.numpy()}`), `.safetensors`, or - only with
`allow_pickle=True`, since unpickling runs code - torch `.pth` / `.pt` files (needs torch).
"""

from __future__ import annotations

import json
import pathlib
import re

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax.errors import ConfigError, MintError
from mint_jax.tokenizer.config import REFERENCE_ARGS, REFERENCE_INIT_ARGS, SDATConfig
from mint_jax.tokenizer.model import SDAT

# torch buffers that carry no parameters of ours (usage monitor of the reference quantizer)
IGNORED_KEYS = ("quantizer.ema_vocab_hit_SV",)
_INDEXED = re.compile(r"^(.*)_(\d+)$")


class ConversionError(MintError):
    pass


def load_state_dict(path, *, allow_pickle: bool = False) -> dict[str, np.ndarray]:
    """A torch state_dict as {key: float32/other numpy array}."""
    p = pathlib.Path(path)
    if not p.is_file():
        raise ConversionError(f"{p}: no such state_dict file")
    suffix = p.suffix.lower()
    if suffix == ".npz":
        with np.load(p, allow_pickle=False) as z:
            return {k: np.asarray(z[k]) for k in z.files}
    if suffix == ".safetensors":
        try:
            from safetensors.numpy import load_file
        except ImportError as e:
            raise ConversionError("reading .safetensors needs the `safetensors` package") from e
        return dict(load_file(str(p)))
    if suffix in (".pth", ".pt", ".bin", ".ckpt"):
        if not allow_pickle:
            raise ConversionError(
                f"{p}: torch pickle files can run arbitrary code when loaded; pass "
                "--allow-pickle if you trust it, or save it as .npz/.safetensors"
            )
        try:
            import torch
        except ImportError as e:
            raise ConversionError(f"{p}: reading torch pickles needs torch installed") from e
        sd = torch.load(str(p), map_location="cpu", weights_only=False)
        # the release's trainer checkpoint nests the model as trainer.vae_wo_ddp; others as model_state_dict, ...
        for key in ("trainer", "vae_wo_ddp", "model_state_dict", "state_dict", "model"):
            if isinstance(sd, dict) and key in sd and isinstance(sd[key], dict):
                sd = sd[key]
        return {k: v.detach().cpu().numpy() for k, v in sd.items() if hasattr(v, "detach")}
    raise ConversionError(f"{p}: unknown state_dict format '{suffix}' (use .npz, .safetensors or .pth)")


MODEL_KEYS = REFERENCE_ARGS + REFERENCE_INIT_ARGS  # what a release config holds of the model


def read_config(path, **overrides) -> tuple[SDATConfig, dict]:
    """(SDATConfig, {"action_norm_mode", "training_keys"}) from the release's configs: the flat hydra training yaml
    (`SDAT/configs/train.yaml`), the runtime layout its trainer writes into a tokenizer folder and its policy reads
    (`config.yaml` with `horizon`, `model_cfg`, `quant_cfg`; the normalisation mode then comes from the
    `train_config.yaml` beside it), or a JSON of constructor arguments with `horizon` (also the parity fixture's
    `build_vqvae_model_kwargs` layout)."""
    p = pathlib.Path(path)
    d = _read_mapping(p)
    if not isinstance(d, dict):
        raise ConfigError(f"{p}: expected a mapping of settings, got {type(d).__name__}")
    mode = d.get("action_norm_mode")
    if "model_cfg" in d and "quant_cfg" in d:  # the runtime layout
        kwargs = {**(d.get("model_cfg") or {}), **(d.get("quant_cfg") or {})}
        train = p.with_name("train_config.yaml")
        if mode is None and train.is_file():
            sibling = _read_mapping(train)
            mode = sibling.get("action_norm_mode") if isinstance(sibling, dict) else None
    else:
        kwargs = d.get("build_vqvae_model_kwargs", d)
    horizon = d.get("horizon", kwargs.get("horizon"))
    if horizon is None:
        raise ConfigError(f"{p}: needs 'horizon' (the action chunk length) beside the model's arguments")
    model = {k: kwargs[k] for k in MODEL_KEYS if k in kwargs}
    if "codebook_size" not in model:
        raise ConfigError(f"{p}: no 'codebook_size': not an SDAT config (keys: {sorted(kwargs)[:12]} ...)")
    info = {
        "action_norm_mode": mode,
        "training_keys": sorted(k for k in kwargs if k not in MODEL_KEYS and k != "horizon"),
    }
    return SDATConfig.reference(model, int(horizon), **overrides), info


def _read_mapping(p: pathlib.Path):
    try:
        text = p.read_text()
        if p.suffix.lower() in (".yaml", ".yml"):
            import yaml

            return yaml.safe_load(text)
        return json.loads(text)
    except Exception as e:  # OSError, yaml's and json's errors
        raise ConfigError(f"{p}: cannot read the tokenizer config ({type(e).__name__}: {e})") from None


def load_reference_config(path, **overrides) -> SDATConfig:
    """The SDATConfig of `read_config`."""
    return read_config(path, **overrides)[0]


def torch_key(path: tuple[str, ...], cfg) -> str:
    """Our parameter path -> the torch state_dict key that holds it."""
    *mods, leaf = path
    if mods == ["quantizer"] and leaf == "embedding":
        return "quantizer.embedding.weight"
    parts = []
    for i, m in enumerate(mods):
        hit = _INDEXED.match(m)
        if m.startswith("quant_resi_") and mods[:i] == ["quantizer"]:
            j = m.rsplit("_", 1)[1]
            if cfg.share_quant_resi == 1:
                parts.append("quant_resi.qresi")
            elif cfg.share_quant_resi > 1:
                parts.append(f"quant_resi.qresi_ls.{j}")
            else:
                parts.append(f"quant_resi.{j}")
        elif hit and not (i > 0 and mods[i - 1] == "mid"):
            parts.append(f"{hit.group(1)}.{hit.group(2)}")
        else:
            parts.append(m)
    return ".".join(parts + ["bias" if leaf == "bias" else "weight"])


def to_ours(x: np.ndarray, leaf: str) -> np.ndarray:
    if leaf == "kernel" and x.ndim == 3:
        return np.ascontiguousarray(x.transpose(2, 1, 0))
    if leaf == "kernel" and x.ndim == 2:
        return np.ascontiguousarray(x.T)
    return x


def to_torch(x: np.ndarray, leaf: str) -> np.ndarray:
    """Inverse of `to_ours` (e.g. to compare gradients in torch layout)."""
    return to_ours(x, leaf)  # both transposes are involutions


def _template(cfg):

    a = jnp.zeros((1, cfg.horizon, cfg.action_dim), jnp.float32)
    return jax.eval_shape(lambda: SDAT(cfg).init(jax.random.PRNGKey(0), a))["params"]


def convert_state_dict(state_dict: dict, cfg) -> dict:
    """torch state_dict -> our params (nested dict of float32 numpy arrays); exact copies."""

    template = _template(cfg)
    flat, treedef = jax.tree_util.tree_flatten_with_path(template)
    used, missing, bad, leaves = set(), [], [], []
    for path, spec in flat:
        names = tuple(getattr(k, "key", str(k)) for k in path)
        key = torch_key(names, cfg)
        if key not in state_dict:
            missing.append(f"{key} (for {'/'.join(names)}, shape {tuple(spec.shape)})")
            leaves.append(None)
            continue
        used.add(key)
        x = to_ours(np.asarray(state_dict[key]), names[-1])
        if tuple(x.shape) != tuple(spec.shape):
            bad.append(
                f"{key}: torch shape {tuple(np.asarray(state_dict[key]).shape)} -> "
                f"{tuple(x.shape)}, expected {tuple(spec.shape)}"
            )
        leaves.append(x.astype(np.float32))
    unexpected = sorted(k for k in state_dict if k not in used and k not in IGNORED_KEYS)
    problems = []
    if missing:
        problems.append(
            f"{len(missing)} missing key(s): " + "; ".join(missing[:8]) + (" ..." if len(missing) > 8 else "")
        )
    if bad:
        problems.append(f"{len(bad)} mis-shaped key(s): " + "; ".join(bad[:8]) + (" ..." if len(bad) > 8 else ""))
    if unexpected:
        problems.append(
            f"{len(unexpected)} unexpected key(s): "
            + ", ".join(unexpected[:8])
            + (" ..." if len(unexpected) > 8 else "")
        )
    if problems:
        raise ConversionError("state_dict does not match the configured SDAT: " + " | ".join(problems))
    return jax.tree_util.tree_unflatten(treedef, leaves)


def params_to_torch(params: dict, cfg) -> dict[str, np.ndarray]:
    """Our params (or gradients) -> {torch key: array in torch layout}."""

    out = {}
    for path, x in jax.tree_util.tree_flatten_with_path(params)[0]:
        names = tuple(getattr(k, "key", str(k)) for k in path)
        out[torch_key(names, cfg)] = to_torch(np.asarray(x), names[-1])
    return out
