"""The authors' released MINT-4B (RenMing-Huang/MINT, `policy/lerobot_policy_mint`: a LeRobot 0.5.1 policy, e.g.
`hf://huangrm/MINT-libero-130`) read as published, and its parameters mapped onto our MINT-4B tree.

    rel = read_release("hf://huangrm/MINT-libero-130", tokenizer="hf://huangrm/MINT-tokenizer-libero-130")
    fields = policy_fields(rel)                    # what `PolicyConfig` needs (policy/weights.py builds it)
    params = map_params(rel.state_dict, like)      # like: our tree's shapes (`jax.eval_shape` of the init)
    tok = sdat_params(rel)                         # the SDAT inside the policy -> our SDAT tree

The folder (LeRobot's `save_pretrained`): `config.json` (the `MINTConfig`, "type": "mint"), `model.safetensors`
(the whole policy's state dict: PaliGemma, the Gemma action expert, the SDAT, MINT's heads; keys with or without
LeRobot's `model.` prefix), and the processors' statistics (`policy_preprocessor*_normalizer_processor.safetensors`,
flat `observation.state.q01`, `action.q99`, ...). The SDAT's quantizer settings (patch_nums, codebook size/dim,
znorm, quant_resi, ...) are not in config.json: the release reads them from the tokenizer's `config.yaml`
(`--policy.vqvae_name_or_path`), so `tokenizer=` names that folder unless the policy folder has one.

Names (LeRobot's PyTorch π0.5 = HF transformers' PaliGemma / Gemma) -> ours (openpi's), torch (out, in) kernels
transposed, per-layer tensors stacked on a leading depth axis, heads split (N heads, H head dim):

    paligemma_with_expert.paligemma.model.vision_tower.vision_model.
        embeddings.patch_embedding (O,I,kh,kw)           PaliGemma/img/embedding (kh,kw,I,O)
        embeddings.position_embedding (P,W)              PaliGemma/img/pos_embedding (1,P,W)
        encoder.layers.i.layer_norm1|2                   .../encoderblock/LayerNorm_0|1
        encoder.layers.i.self_attn.q|k|v_proj            .../MultiHeadDotProductAttention_0/query|key|value (W,N,H)
        encoder.layers.i.self_attn.out_proj              .../MultiHeadDotProductAttention_0/out (N,H,W)
        encoder.layers.i.mlp.fc1|fc2                     .../MlpBlock_0/Dense_0|1
        post_layernorm                                   PaliGemma/img/Transformer/encoder_norm
    paligemma_with_expert.paligemma.model.multi_modal_projector.linear   PaliGemma/img/head
    paligemma_with_expert.paligemma.model.language_model.   (expert 0)   PaliGemma/llm/... (no suffix)
    paligemma_with_expert.gemma_expert.model.               (expert 1)   PaliGemma/llm/..._1
        embed_tokens (V,D) [expert 0 only]               embedder/input_embedding
        layers.i.self_attn.q_proj (N*H,D)                layers/attn/q_einsum/w (L,N,D,H)
        layers.i.self_attn.k_proj, v_proj (K*H,D)        layers/attn/kv_einsum/w (L,2,K,D,H)
        layers.i.self_attn.o_proj (D,N*H)                layers/attn/attn_vec_einsum/w (L,N,H,D)
        layers.i.input_layernorm | post_attention_layernorm   layers/pre_attention_norm | pre_ffw_norm (scale)
        layers.i.mlp.gate_proj, up_proj | down_proj      layers/mlp/gating_einsum (L,2,D,F) | linear (L,F,D)
        norm                                             final_norm
    sos_token (1,1,W)                                    sos (W,)
    level_embs (K,W)                                     level_embedding (K,W)   (suffix only, scale k -> row k)
    vq_code_in_proj | vq_code_out_proj                   code_in_proj | code_out_proj
    multi_scale_vqvae.*                                  the frozen SDAT (`interop/sdat_torch.py`)

Both use the same numbers where the names differ: RMSNorm x * (1 + w), embeddings x sqrt(D), RoPE on the two
halves of the head dim (base 1e4), GELU (tanh), positions cumsum(valid) - 1, greedy decoding, intent E[idx_1].
A leaf of ours no release tensor fills, a release tensor nothing of ours takes, or a shape that differs is one
`ConversionError` listing them (path and shape). Safetensors are read here (bfloat16 too: widened to float32);
a torch pickle (`.pth` / `.bin`) only with `allow_pickle`.

MINT-Light (`"type": "mint_light"`, `huangrm/MINT-light-libero-130`) is refused with the list of its parts this
project lacks (`MINT_LIGHT_MISSING`).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import re
import struct

import jax
import numpy as np

from mint_jax import hub
from mint_jax.errors import ConfigError
from mint_jax.interop import sdat_release, sdat_torch
from mint_jax.interop.sdat_torch import ConversionError
from mint_jax.tokenizer.config import SDATConfig

PREFIX = "model."  # LeRobot's policy wraps the network as `self.model`
VISION = "paligemma_with_expert.paligemma.model.vision_tower.vision_model."
PROJECTOR = "paligemma_with_expert.paligemma.model.multi_modal_projector.linear."
EXPERTS = ("paligemma_with_expert.paligemma.model.language_model.", "paligemma_with_expert.gemma_expert.model.")
SDAT_PREFIX = "multi_scale_vqvae."
# release variant names -> (our PolicyConfig.paligemma, the Gemma variants it implies); 'dummy' is openpi's tiny size
# (the parity fixture's: the release's own config lists only gemma_300m / gemma_2b)
VLM_VARIANTS = {"gemma_2b": "pi05", "dummy": "dummy"}
EXPERT_VARIANTS = {"pi05": ("gemma_300m", "gemma_2b"), "dummy": ("dummy",)}
MINT_LIGHT_MISSING = (
    "DINOv3 ViT-L/16 image encoder (frozen, 2 cameras x 196 patch tokens; mint_jax has DINOv2 and SigLIP only)",
    "SigLIP2-so400m text encoder (frozen language tokens and pooled condition; mint_jax has byte, BERT and "
    "PaliGemma text)",
    "cross-attention to the language tokens in every second AdaLN block (mint_jax's MINT-30M blocks are "
    "self-attention only)",
    "row + column patch embeddings of the context (mint_jax learns one embedding per patch)",
)
_DTYPES = {
    "F64": np.float64,
    "F32": np.float32,
    "F16": np.float16,
    "I64": np.int64,
    "I32": np.int32,
    "I16": np.int16,
    "I8": np.int8,
    "U8": np.uint8,
    "BOOL": np.bool_,
}


# ------------------------------------------------------------------------------ files
def read_safetensors(path) -> dict[str, np.ndarray]:
    """{key: array} of a `.safetensors` file, read from its header and memory-mapped (bfloat16 -> float32)."""
    p = pathlib.Path(path)
    try:
        with open(p, "rb") as f:
            (n,) = struct.unpack("<Q", f.read(8))
            header = json.loads(f.read(n))
    except (OSError, struct.error, ValueError) as e:
        raise ConversionError(f"{p}: not a readable safetensors file ({type(e).__name__}: {e})") from None
    header.pop("__metadata__", None)
    data = np.memmap(p, dtype=np.uint8, mode="r", offset=8 + n)
    out = {}
    for key, spec in header.items():
        start, end = spec["data_offsets"]
        raw, shape = data[start:end], tuple(spec["shape"])
        if spec["dtype"] == "BF16":
            out[key] = (raw.view(np.uint16).astype(np.uint32) << 16).view(np.float32).reshape(shape)
        elif spec["dtype"] in _DTYPES:
            out[key] = raw.view(_DTYPES[spec["dtype"]]).reshape(shape)
        else:
            raise ConversionError(f"{p}: tensor {key} has dtype {spec['dtype']}, which this reader does not know")
    return out


def load_state_dict(path, *, allow_pickle: bool = False) -> dict[str, np.ndarray]:
    """A policy state dict: `.safetensors` (read here), `.npz`, or a torch pickle with `allow_pickle`."""
    p = pathlib.Path(path)
    if p.suffix.lower() == ".safetensors":
        if not p.is_file():
            raise ConversionError(f"{p}: no such state_dict file")
        return read_safetensors(p)
    return sdat_torch.load_state_dict(p, allow_pickle=allow_pickle)


def strip_prefix(sd: dict) -> dict[str, np.ndarray]:
    """Keys without LeRobot's `model.` (its `from_pretrained` accepts both)."""
    return {k[len(PREFIX) :] if k.startswith(PREFIX) else k: v for k, v in sd.items()}


@dataclasses.dataclass
class Release:
    folder: pathlib.Path
    config: dict  # config.json
    state_dict: dict[str, np.ndarray]  # keys without `model.`
    stats: dict[str, dict[str, np.ndarray]] | None  # feature -> stat -> array (the preprocessor's normalizer)
    sdat_cfg: SDATConfig
    sdat_info: dict  # action_norm_mode, config file, ...
    sdat_state_dict: dict[str, np.ndarray]  # the policy's own copy of the SDAT, or the tokenizer folder's
    files: dict[str, str]


def _json(p: pathlib.Path) -> dict:
    try:
        d = json.loads(p.read_text())
    except (OSError, ValueError) as e:
        raise ConversionError(f"{p}: cannot read ({type(e).__name__}: {e})") from None
    if not isinstance(d, dict):
        raise ConversionError(f"{p}: expected a JSON object")
    return d


def _weights_file(d: pathlib.Path, allow_pickle: bool) -> pathlib.Path:
    if (d / "model.safetensors").is_file():
        return d / "model.safetensors"
    for pattern in ("*.pth", "*.bin", "*.pt"):
        found = sorted(d.glob(pattern))
        if found:
            return found[0]  # load_state_dict refuses it without allow_pickle, naming the flag
    raise ConversionError(f"{d}: no policy weights (model.safetensors) in the folder")


def read_stats(d: pathlib.Path) -> tuple[dict | None, str | None]:
    """The normalizer's statistics ({feature: {stat: array}}) of a LeRobot policy folder, or (None, None)."""
    files = sorted(d.glob("policy_preprocessor*normalizer_processor.safetensors")) or sorted(
        d.glob("policy_postprocessor*unnormalizer_processor.safetensors")
    )
    if not files:
        return None, None
    stats: dict[str, dict[str, np.ndarray]] = {}
    for key, v in read_safetensors(files[0]).items():
        feature, _, stat = key.rpartition(".")
        stats.setdefault(feature, {})[stat] = np.asarray(v, np.float64)
    return stats, str(files[0])


def tokenizer_config(path: pathlib.Path) -> tuple[SDATConfig, dict]:
    """(SDATConfig, info) of the tokenizer's config, in any of the release's layouts (`sdat_torch.read_config`)."""
    try:
        return sdat_torch.read_config(path)
    except ConfigError as e:
        raise ConversionError(str(e)) from None


def read_release(folder, *, tokenizer=None, allow_pickle: bool = False) -> Release:
    """A released MINT-4B folder (or `hf://` repo): config, state dict, statistics, and the SDAT (its config from
    `tokenizer` or the folder's `config.yaml`; its weights from the policy's state dict, else the tokenizer's)."""
    d = pathlib.Path(hub.resolve(str(folder))).expanduser()
    if not d.is_dir():
        raise ConversionError(f"{d}: no such policy folder")
    cfg_file = d / "config.json"
    if not cfg_file.is_file():
        raise ConversionError(f"{d}: no config.json (a LeRobot policy folder has config.json + model.safetensors)")
    config = _json(cfg_file)
    kind = config.get("type")
    if kind == "mint_light":
        raise ConversionError(
            f"{d}: a MINT-Light policy; mint_jax cannot represent it, it lacks: " + "; ".join(MINT_LIGHT_MISSING)
        )
    if kind != "mint":
        raise ConversionError(f"{cfg_file}: policy type {kind!r}, not the release's MINT-4B ('mint')")
    weights = _weights_file(d, allow_pickle)
    sd = strip_prefix(load_state_dict(weights, allow_pickle=allow_pickle))
    stats, stats_file = read_stats(d)
    tok_dir = pathlib.Path(hub.resolve(str(tokenizer))).expanduser() if tokenizer else d
    yaml_files = [tok_dir / n for n in sdat_release.CONFIG_NAMES if (tok_dir / n).is_file() and n != "config.json"]
    if not yaml_files:
        raise ConversionError(
            f"{tok_dir}: no tokenizer config.yaml. The release's config.json lacks the SDAT's quantizer settings "
            "(patch_nums, codebook_size, codebook_dim, znorm, quant_resi, share_quant_resi, quant_conv_ks): LeRobot "
            "reads them from the tokenizer folder (--policy.vqvae_name_or_path); pass --tokenizer DIR|hf://"
            "huangrm/MINT-tokenizer-libero-130"
        )
    sdat_cfg, sdat_info = tokenizer_config(yaml_files[0])
    sdat_sd = {k[len(SDAT_PREFIX) :]: v for k, v in sd.items() if k.startswith(SDAT_PREFIX)}
    sdat_weights = str(weights)
    if not sdat_sd:
        _, tok_weights = sdat_release.release_files(tok_dir)
        sdat_sd = sdat_release.strip_prefixes(sdat_torch.load_state_dict(tok_weights, allow_pickle=allow_pickle), "")
        sdat_weights = str(tok_weights)
    files = {
        "config": str(cfg_file),
        "weights": str(weights),
        "stats": stats_file,
        "tokenizer_config": str(yaml_files[0]),
        "tokenizer_weights": sdat_weights,
    }
    return Release(d, config, sd, stats, sdat_cfg, sdat_info, sdat_sd, files)


# ------------------------------------------------------------------------------ config
def _image_keys(config: dict) -> list[str]:
    feats = config.get("input_features") or {}
    keys = [k for k, f in feats.items() if isinstance(f, dict) and f.get("type") == "VISUAL"]
    return keys + [f"observation.images.empty_camera_{i}" for i in range(int(config.get("empty_cameras", 0)))]


def camera_names(image_keys: list[str]) -> tuple[str, ...]:
    """Our camera names for the release's image features, in its order: the first two are mint's 'primary' and
    'wrist' (LIBERO's agent-view and wrist images, openpi's order), the rest keep their LeRobot names."""
    base = ("primary", "wrist")
    return tuple(base[i] if i < 2 else k.rsplit(".", 1)[-1] for i, k in enumerate(image_keys))


def policy_fields(rel: Release) -> dict:
    """What our `PolicyConfig` needs from the release's config.json (checked against what our tree can be)."""
    c = rel.config
    problems = []
    vlm, expert = c.get("paligemma_variant", "gemma_2b"), c.get("action_expert_variant", "gemma_300m")
    paligemma = VLM_VARIANTS.get(vlm)
    if paligemma is None:
        problems.append(f"paligemma_variant {vlm!r} (mint_jax's PaliGemma is {sorted(VLM_VARIANTS)})")
    elif expert not in EXPERT_VARIANTS[paligemma]:
        problems.append(f"action_expert_variant {expert!r} with {vlm!r} (mint_jax: {EXPERT_VARIANTS[paligemma]})")
    res = tuple(c.get("image_resolution", (224, 224)))
    if res != (224, 224):
        problems.append(f"image_resolution {list(res)} (mint_jax's SigLIP takes 224 x 224)")
    keys = _image_keys(c)
    if not keys:
        problems.append("no image features in input_features")
    chunk = int(c.get("chunk_size", rel.sdat_cfg.horizon))
    if chunk != rel.sdat_cfg.horizon:
        problems.append(f"chunk_size {chunk} but the tokenizer's horizon is {rel.sdat_cfg.horizon}")
    for k in ("ch", "ch_mult"):
        if k in c and c[k] is not None and list(np.atleast_1d(c[k])) != list(np.atleast_1d(getattr(rel.sdat_cfg, k))):
            problems.append(f"config.json {k}={c[k]} but the tokenizer config has {getattr(rel.sdat_cfg, k)}")
    if problems:
        raise ConversionError(f"{rel.files['config']}: not representable in mint_jax: " + "; ".join(problems))
    action = (c.get("output_features") or {}).get("action", {})
    return {
        "paligemma": paligemma,
        "expert": expert if paligemma == "pi05" else "dummy",
        "cameras": camera_names(keys),
        "image_keys": keys,
        "state_dim": int(c.get("max_state_dim", 32)),
        "max_text_len": int(c.get("tokenizer_max_length", 200)),
        "dtype": c.get("dtype", "float32"),
        "n_action_steps": int(c.get("n_action_steps", 4)),
        "action_dim": int((action.get("shape") or [7])[0]),
        "scales": tuple(rel.sdat_cfg.scales),
        "codebook_size": rel.sdat_cfg.codebook_size,
        "code_dim": rel.sdat_cfg.code_dim,
    }


MODES = {"QUANTILES": "quantile", "MEAN_STD": "mean_std", "IDENTITY": "none"}


def norm_stats_asset(rel: Release) -> dict | None:
    """The release's state / action statistics as our `norm_stats` asset (openpi layout), or None without them.
    LeRobot's QUANTILES is ours 'quantile' (2 (x - q01) / (q99 - q01) - 1; ours adds 1e-6 to the range) without
    clipping; the gripper (the action's last dim) stays binary in mint (the release unnormalises its +-1 with
    the gripper's quantiles: the identity for LIBERO's q01 = -1, q99 = 1)."""
    if rel.stats is None:
        return None
    mapping = rel.config.get("normalization_mapping") or {"STATE": "QUANTILES", "ACTION": "QUANTILES"}
    modes = {MODES.get(str(mapping.get(k)), str(mapping.get(k))) for k in ("STATE", "ACTION")}
    if len(modes) != 1 or not modes <= set(MODES.values()):
        raise ConversionError(
            f"{rel.files['config']}: normalization_mapping STATE {mapping.get('STATE')} / ACTION "
            f"{mapping.get('ACTION')}: mint normalises state and actions with one mode of {sorted(MODES)}"
        )
    out = {}
    for ours, feature in (("state", "observation.state"), ("actions", "action")):
        st = rel.stats.get(feature)
        missing = [s for s in ("mean", "std", "q01", "q99") if st is None or s not in st]
        if missing:
            raise ConversionError(f"{rel.files['stats']}: no {', '.join(f'{feature}.{s}' for s in missing)}")
        out[ours] = {s: [float(x) for x in np.ravel(st[s])] for s in ("mean", "std", "q01", "q99")}
    return {
        "normalization": modes.pop(),
        "clip_normalized": False,
        "norm_stats": out,
        "metadata": {"source": rel.files["stats"], "lerobot_normalization_mapping": mapping},
    }


# ------------------------------------------------------------------------------ parameters
class _Reader:
    def __init__(self, sd: dict):
        self.sd, self.used, self.missing = sd, set(), []

    def get(self, key: str):
        if key not in self.sd:
            self.missing.append(key)
            return None
        self.used.add(key)
        return np.asarray(self.sd[key], np.float32)

    def stack(self, fmt: str, n: int, fn=lambda x: x):
        xs = [self.get(fmt.format(i=i)) for i in range(n)]
        return None if any(x is None for x in xs) else np.stack([fn(x) for x in xs])


def _heads_in(w, shape):  # torch (N*H, D) -> (N, D, H), shape = (..., N, D, H)
    n, d, h = shape[-3:]
    return w.reshape(n, h, d).transpose(0, 2, 1)


def _vision_leaf(r: _Reader, name: str, shape):
    L = shape[0] if name.startswith("Transformer/encoderblock") else 0  # noqa: N806
    lay = VISION + "encoder.layers.{i}."
    attn = {"query": "q_proj", "key": "k_proj", "value": "v_proj"}
    fixed = {
        "embedding/kernel": lambda: _t(r.get(VISION + "embeddings.patch_embedding.weight"), (2, 3, 1, 0)),
        "embedding/bias": lambda: r.get(VISION + "embeddings.patch_embedding.bias"),
        "pos_embedding": lambda: _t(r.get(VISION + "embeddings.position_embedding.weight"), None, lead=True),
        "Transformer/encoder_norm/scale": lambda: r.get(VISION + "post_layernorm.weight"),
        "Transformer/encoder_norm/bias": lambda: r.get(VISION + "post_layernorm.bias"),
        "head/kernel": lambda: _t(r.get(PROJECTOR + "weight"), (1, 0)),
        "head/bias": lambda: r.get(PROJECTOR + "bias"),
    }
    if name in fixed:
        return fixed[name]()
    m = re.fullmatch(r"Transformer/encoderblock/(.+)/(kernel|bias|scale)", name)
    if not m:
        return None
    mod, leaf = m.groups()
    torch_leaf = "bias" if leaf == "bias" else "weight"
    if mod in ("LayerNorm_0", "LayerNorm_1"):
        return r.stack(lay + f"layer_norm{int(mod[-1]) + 1}.{torch_leaf}", L)
    if mod in ("MlpBlock_0/Dense_0", "MlpBlock_0/Dense_1"):
        fc = "fc1" if mod.endswith("0") else "fc2"
        return r.stack(lay + f"mlp.{fc}.{torch_leaf}", L, (lambda x: x.T) if leaf == "kernel" else (lambda x: x))
    m = re.fullmatch(r"MultiHeadDotProductAttention_0/(query|key|value|out)", mod)
    if not m:
        return None
    part = m.group(1)
    key = lay + f"self_attn.{attn.get(part, 'out_proj')}.{torch_leaf}"
    if part == "out":  # (W, N*H) -> (N, H, W); bias (W,)
        n, h, w = shape[1:] if leaf == "kernel" else (0, 0, 0)
        return r.stack(key, L, (lambda x: x.T.reshape(n, h, w)) if leaf == "kernel" else (lambda x: x))
    n, h = shape[-2:]
    if leaf == "kernel":  # (N*H, W) -> (W, N, H)
        return r.stack(key, L, lambda x: x.T.reshape(x.shape[1], n, h))
    return r.stack(key, L, lambda x: x.reshape(n, h))


def _t(x, axes, lead: bool = False):
    if x is None:
        return None
    x = x[None] if lead else x
    return np.ascontiguousarray(x.transpose(axes)) if axes else x


def _llm_leaf(r: _Reader, name: str, shape):
    m = re.fullmatch(r"(.+?)(_1)?(/.*)?", name)
    base, suffix, rest = m.group(1), m.group(2), m.group(3) or ""
    if base == "embedder" and rest == "/input_embedding":
        return r.get(EXPERTS[0] + "embed_tokens.weight")
    if base == "final_norm" and rest == "/scale":
        return r.get(EXPERTS[1 if suffix else 0] + "norm.weight")
    m = re.fullmatch(r"layers/(attn/)?([a-z_]+?)(_1)?(/w|/scale)?", name)
    if not m:
        return None
    e, mod, L = EXPERTS[1 if m.group(3) else 0], m.group(2), shape[0]  # noqa: N806
    lay = e + "layers.{i}."
    if mod == "q_einsum":
        return r.stack(lay + "self_attn.q_proj.weight", L, lambda x: _heads_in(x, shape))
    if mod in ("kv_einsum", "qkv_einsum"):
        names = ("k_proj", "v_proj") if mod == "kv_einsum" else ("q_proj", "k_proj", "v_proj")
        parts = [r.stack(lay + f"self_attn.{p}.weight", L, lambda x: _heads_in(x, shape)) for p in names]
        return None if any(p is None for p in parts) else np.stack(parts, axis=1)
    if mod == "attn_vec_einsum":  # (D, N*H) -> (N, H, D)
        return r.stack(lay + "self_attn.o_proj.weight", L, lambda x: x.T.reshape(shape[1:]))
    if mod == "pre_attention_norm":
        return r.stack(lay + "input_layernorm.weight", L)
    if mod == "pre_ffw_norm":
        return r.stack(lay + "post_attention_layernorm.weight", L)
    return None


def _mlp_leaf(r: _Reader, name: str, shape):
    m = re.fullmatch(r"layers/mlp(_1)?/(gating_einsum|linear)", name)
    if not m:
        return None
    lay, L = EXPERTS[1 if m.group(1) else 0] + "layers.{i}.mlp.", shape[0]  # noqa: N806
    if m.group(2) == "linear":
        return r.stack(lay + "down_proj.weight", L, lambda x: x.T)
    gate, up = r.stack(lay + "gate_proj.weight", L, lambda x: x.T), r.stack(lay + "up_proj.weight", L, lambda x: x.T)
    return None if gate is None or up is None else np.stack([gate, up], axis=1)


def _head_leaf(r: _Reader, name: str, shape):
    rules = {
        "sos": lambda: None if (x := r.get("sos_token")) is None else x.reshape(-1),
        "level_embedding": lambda: r.get("level_embs.weight"),
        "code_in_proj/kernel": lambda: _t(r.get("vq_code_in_proj.weight"), (1, 0)),
        "code_in_proj/bias": lambda: r.get("vq_code_in_proj.bias"),
        "code_out_proj/kernel": lambda: _t(r.get("vq_code_out_proj.weight"), (1, 0)),
        "code_out_proj/bias": lambda: r.get("vq_code_out_proj.bias"),
    }
    return rules[name]() if name in rules else None


def _leaf(r: _Reader, keys: list[str], shape):
    name = "/".join(keys)
    if keys[:2] == ["PaliGemma", "img"]:
        return _vision_leaf(r, "/".join(keys[2:]), shape)
    if keys[:2] == ["PaliGemma", "llm"]:
        sub = "/".join(keys[2:])
        return _mlp_leaf(r, sub, shape) if sub.startswith("layers/mlp") else _llm_leaf(r, sub, shape)
    return _head_leaf(r, name, shape)


def map_params(sd: dict, like, where: str = "the release") -> dict:
    """Our MINT-4B params (nested dict of float32 numpy arrays, the tree of `like`: shapes, e.g. `jax.eval_shape` of
    the init) from the release's state dict (keys without `model.`; the SDAT's `multi_scale_vqvae.*` are left to
    `sdat_params`). Every leaf is checked: unmapped leaves, missing keys, shapes, and release tensors left over
    are one `ConversionError`."""
    r = _Reader(sd)
    flat, treedef = jax.tree_util.tree_flatten_with_path(like)
    leaves, unmapped, bad = [], [], []
    for kp, spec in flat:
        keys = [str(getattr(k, "key", k)) for k in kp]
        n_missing = len(r.missing)
        x = _leaf(r, keys, tuple(spec.shape))
        if x is None:
            if len(r.missing) == n_missing:
                unmapped.append(f"{'/'.join(keys)} {tuple(spec.shape)}")
            leaves.append(None)
            continue
        if tuple(x.shape) != tuple(spec.shape):
            bad.append(f"{'/'.join(keys)}: from the release {tuple(x.shape)}, mint_jax needs {tuple(spec.shape)}")
        leaves.append(np.asarray(x, np.float32))
    extra = sorted(k for k in sd if k not in r.used and not k.startswith(SDAT_PREFIX))
    problems = []
    for label, items in (
        ("key(s) missing from the release", sorted(set(r.missing))),
        ("leaf(s) of mint_jax's tree no release tensor maps to", unmapped),
        ("shape mismatch(es)", bad),
        ("release tensor(s) mint_jax's tree has no place for", [f"{k} {tuple(np.shape(sd[k]))}" for k in extra]),
    ):
        if items:
            shown = "; ".join(items[:10]) + (f"; ... ({len(items) - 10} more)" if len(items) > 10 else "")
            problems.append(f"{len(items)} {label}: {shown}")
    if problems:
        raise ConversionError(f"{where}: the state dict does not map onto mint_jax's MINT-4B: " + " | ".join(problems))
    return jax.tree_util.tree_unflatten(treedef, leaves)


def sdat_params(rel: Release, gripper: str = "canonical") -> tuple[dict, SDATConfig]:
    """The SDAT inside the policy -> (our SDAT params, config); `gripper` 'canonical' maps the release's -1/+1
    gripper classes onto mint's (1 = open, 0 = closed; `sdat_release.canonical_gripper`), 'release' keeps them."""
    if gripper not in sdat_release.GRIPPER_MODES:
        raise ConversionError(f"gripper must be one of {sdat_release.GRIPPER_MODES}, got {gripper!r}")
    try:
        params = sdat_torch.convert_state_dict(rel.sdat_state_dict, rel.sdat_cfg)
    except ConversionError as e:
        raise ConversionError(f"{rel.files['tokenizer_weights']} (multi_scale_vqvae.*): {e}") from None
    if gripper == "canonical":
        return sdat_release.canonical_gripper(params, rel.sdat_cfg)
    return params, rel.sdat_cfg
