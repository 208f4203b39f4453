"""DINOv2 ViT image encoder (frozen) with the HF `Dinov2Model` layout and safetensors loading.

    cfg = Dinov2Config.from_dir(path)                         # config.json of the HF model folder
    params = load_dinov2_params(path)                         # model.safetensors -> our tree
    tokens_BPD = Dinov2(cfg).apply({"params": params}, images_uint8)   # patch tokens after the final LN

Forward (HF Dinov2Model, no registers): pixels -> ImageNet mean/std normalised -> Conv(D, p, stride p)
-> prepend CLS -> + position embeddings (interpolated to the input grid like HF: bicubic, antialiased,
align_corners False — done here as a constant separable matrix, `resize_matrix`) -> L pre-LN blocks
`x += ls1 * Attn(LN1(x)); x += ls2 * MLP(LN2(x))` (exact GELU, layer scale) -> final `layernorm`.
Returns the patch tokens (B, P, D) (the CLS token is dropped; OpenVLA-style patch features).

Tree: HF module paths with dots folded into underscores two levels deep, Linear weights transposed,
Conv2d weight (O, I, kh, kw) -> kernel (kh, kw, I, O), LayerNorm weight -> scale:

    embeddings_cls_token, embeddings_position_embeddings, embeddings_patch_embeddings_projection/{kernel,bias}
    encoder_layer_N/{norm1, attention_attention_{query,key,value}, attention_output_dense, layer_scale1_lambda1,
                     norm2, mlp_fc1, mlp_fc2, layer_scale2_lambda1}, layernorm
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn

from mint_jax.errors import MintError
from mint_jax.models.hf import load_nested

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)


class Dinov2WeightsError(MintError):
    pass


@dataclasses.dataclass(frozen=True)
class Dinov2Config:
    hidden_size: int = 1024
    num_hidden_layers: int = 24
    num_attention_heads: int = 16
    mlp_ratio: int = 4
    patch_size: int = 14
    image_size: int = 518  # the grid of the stored position embeddings (37 x 37 for 518 / 14)
    layer_norm_eps: float = 1e-6
    layerscale_value: float = 1.0

    @staticmethod
    @functools.lru_cache(maxsize=8)
    def from_dir(path) -> Dinov2Config:
        f = pathlib.Path(path) / "config.json"
        try:
            d = json.loads(f.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise Dinov2WeightsError(f"{f}: cannot read the DINOv2 config ({e})") from None
        if d.get("model_type", "dinov2") != "dinov2":
            raise Dinov2WeightsError(f"{f}: model_type {d.get('model_type')!r}, expected 'dinov2'")
        if d.get("use_swiglu_ffn") or d.get("num_register_tokens"):
            raise Dinov2WeightsError(f"{f}: SwiGLU FFN / register tokens (giant, -reg variants) are not supported")
        if d.get("hidden_act", "gelu") != "gelu":
            raise Dinov2WeightsError(f"{f}: hidden_act {d['hidden_act']!r} unsupported (gelu only)")
        names = {f.name for f in dataclasses.fields(Dinov2Config)}
        return Dinov2Config(**{k: v for k, v in d.items() if k in names})


def _cubic(x: np.ndarray, a: float = -0.5) -> np.ndarray:
    x = np.abs(x)
    return np.where(x < 1, ((a + 2) * x - (a + 3)) * x * x + 1, np.where(x < 2, (((x - 5) * x + 8) * x - 4) * a, 0.0))


def resize_matrix(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) antialiased bicubic resampling (align_corners False; the PIL / torch `antialias=True`
    separable filter: support 2 * scale when downsampling, weights normalised per output)."""
    scale = n_in / n_out
    fscale = max(scale, 1.0)
    support = 2.0 * fscale
    m = np.zeros((n_out, n_in), np.float64)
    for i in range(n_out):
        center = (i + 0.5) * scale
        lo = max(int(center - support + 0.5), 0)
        hi = min(int(center + support + 0.5), n_in)
        j = np.arange(lo, hi)
        w = _cubic((j - center + 0.5) / fscale)
        m[i, lo:hi] = w / w.sum()
    return m


class _Layer(nn.Module):
    cfg: Dinov2Config

    @nn.compact
    def __call__(self, x):
        c = self.cfg
        d, n = c.hidden_size, c.num_attention_heads
        h = d // n
        b, l, _ = x.shape
        y = nn.LayerNorm(epsilon=c.layer_norm_eps, name="norm1")(x)
        q, k, v = (
            nn.Dense(d, name=f"attention_attention_{t}")(y).reshape(b, l, n, h) for t in ("query", "key", "value")
        )
        a = jax.nn.softmax(jnp.einsum("BTNH,BSNH->BNTS", q, k) / math.sqrt(h), axis=-1)
        a = jnp.einsum("BNTS,BSNH->BTNH", a, v).reshape(b, l, d)
        a = nn.Dense(d, name="attention_output_dense")(a)
        x = x + a * self.param("layer_scale1_lambda1", nn.initializers.constant(c.layerscale_value), (d,))
        y = nn.LayerNorm(epsilon=c.layer_norm_eps, name="norm2")(x)
        y = nn.Dense(d, name="mlp_fc2")(nn.gelu(nn.Dense(d * c.mlp_ratio, name="mlp_fc1")(y), approximate=False))
        return x + y * self.param("layer_scale2_lambda1", nn.initializers.constant(c.layerscale_value), (d,))


class Dinov2(nn.Module):
    cfg: Dinov2Config

    @nn.compact
    def __call__(self, images_BHWC):
        """uint8 (B, H, W, 3) -> patch tokens (B, (H/p)(W/p), D)."""
        c = self.cfg
        x = (images_BHWC.astype(jnp.float32) / 255.0 - IMAGENET_MEAN) / IMAGENET_STD
        x = nn.Conv(
            c.hidden_size,
            (c.patch_size, c.patch_size),
            strides=(c.patch_size, c.patch_size),
            padding="VALID",
            name="embeddings_patch_embeddings_projection",
        )(x)
        b, gh, gw, d = x.shape
        x = x.reshape(b, gh * gw, d)
        cls = self.param("embeddings_cls_token", nn.initializers.zeros, (1, 1, d))
        g0 = c.image_size // c.patch_size
        pos = self.param("embeddings_position_embeddings", nn.initializers.normal(0.02), (1, 1 + g0 * g0, d))
        patch_pos = pos[0, 1:].reshape(g0, g0, d)
        if (gh, gw) != (g0, g0):
            # HF: interpolate in float32 (bicubic, antialias); as constant matrices along rows and columns
            patch_pos = jnp.einsum(
                "hH,wW,HWd->hwd",
                jnp.asarray(resize_matrix(g0, gh), jnp.float32),
                jnp.asarray(resize_matrix(g0, gw), jnp.float32),
                patch_pos,
                precision=jax.lax.Precision.HIGHEST,
            )
        x = jnp.concatenate([jnp.broadcast_to(cls, (b, 1, d)), x], axis=1)
        x = x + jnp.concatenate([pos[:, :1], patch_pos.reshape(1, gh * gw, d)], axis=1)
        for i in range(c.num_hidden_layers):
            x = _Layer(c, name=f"encoder_layer_{i}")(x)
        x = nn.LayerNorm(epsilon=c.layer_norm_eps, name="layernorm")(x)
        return x[:, 1:]


class FrozenDinov2(nn.Module):
    model_dir: str

    @nn.compact
    def __call__(self, images_BHWC):
        return Dinov2(Dinov2Config.from_dir(self.model_dir), name="dinov2")(images_BHWC)


def hf_key_to_path(key: str):
    parts = key.split(".")
    if parts[0] == "dinov2":
        parts = parts[1:]
    if parts[0] in ("pooler", "classifier") or parts[-1] == "mask_token" or parts == ["embeddings", "mask_token"]:
        return None
    if parts[0] == "embeddings":
        if parts[1] in ("cls_token", "position_embeddings"):
            return ("embeddings_" + parts[1],)
        if parts[1] == "mask_token":
            return None
        return ("embeddings_" + "_".join(parts[1:-1]), {"weight": "kernel", "bias": "bias"}[parts[-1]])
    if parts[0] == "layernorm":
        return ("layernorm", {"weight": "scale", "bias": "bias"}[parts[-1]])
    if parts[0] == "encoder" and parts[1] == "layer":
        layer, mod, leaf = f"encoder_layer_{parts[2]}", "_".join(parts[3:-1]), parts[-1]
        if mod.startswith("layer_scale"):
            return (layer, f"{mod}_{leaf}")
        if mod.startswith("norm"):
            return (layer, mod, {"weight": "scale", "bias": "bias"}[leaf])
        return (layer, mod, {"weight": "kernel", "bias": "bias"}[leaf])
    raise Dinov2WeightsError(f"unexpected DINOv2 weight {key!r}")


def load_dinov2_params(path) -> dict:
    """HF `model.safetensors` in `path` -> the `Dinov2` tree (float32)."""

    return load_nested(path, hf_key_to_path, Dinov2WeightsError, "DINOv2")
