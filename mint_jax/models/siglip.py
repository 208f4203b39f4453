"""SigLIP ViT image encoder with openpi's parameter tree (`PaliGemma/img/...`), so the SigLIP of a
π0.5 / PaliGemma checkpoint loads as it is.

Letters: B batch, P patches, D width, N heads, H head dim, F MLP hidden, L layers.

    tokens_BPE, extra = SigLIP(SigLIPConfig.so400m()).apply({"params": params_img}, images_BHWC)

Images are float in [-1, 1] (`to_unit_range` maps uint8 pixels the way openpi's `Observation` does).
Forward (big_vision ViT, as openpi's `siglip.Module` with `pool_type='none'`, learned position
embedding, `scan=True`):

    x = Conv(D, patch, stride patch, VALID) 'embedding' -> (B, P, D) + 'pos_embedding' (1, P, D)
    L x encoderblock:  x += MHA(LN_0(x));  x += Dense_1(gelu_tanh(Dense_0(LN_1(x))))   (scanned: leading L axis)
    x = 'encoder_norm'(x);  pre_logits = x;  tokens = 'head'(x)  (D -> the LLM width; omitted when head_dim=0)

Tree: embedding/{kernel (p, p, 3, D), bias}, pos_embedding, Transformer/encoderblock/{LayerNorm_0,
LayerNorm_1, MultiHeadDotProductAttention_0/{query,key,value,out}, MlpBlock_0/{Dense_0, Dense_1}},
Transformer/encoder_norm, head. Checked against openpi's own outputs
(`fixtures/openpi_pi05_tiny/reference_f32.npz: siglip/<cam>/tokens, pre_logits_2d`).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
from flax import linen as nn

from mint_jax.models.layer_stack import scan_unroll
from mint_jax.models.remat import remat_layer

Dtype = Any


@dataclasses.dataclass(frozen=True)
class SigLIPConfig:
    width: int = 1152
    depth: int = 27
    mlp_dim: int = 4304
    num_heads: int = 16
    patch: int = 14
    image_size: int = 224
    head_dim: int = 2048  # output projection width ('head'); 0: no head (pre-logits are the tokens)

    @staticmethod
    def variant(name: str, image_size: int = 224, head_dim: int = 0) -> SigLIPConfig:
        """big_vision ViT sizes: 'S/16', 'B/16', 'L/16', 'So400m/14' (also '/14' and '/16' patches of each)."""
        sizes = {
            "S": (384, 12, 1536, 6),
            "B": (768, 12, 3072, 12),
            "L": (1024, 24, 4096, 16),
            "So400m": (1152, 27, 4304, 16),
        }
        size, _, patch = name.partition("/")
        if size not in sizes or patch not in ("14", "16"):
            raise ValueError(f"unknown SigLIP variant {name!r}: one of {sorted(sizes)} with /14 or /16 patches")
        w, d, m, h = sizes[size]
        return SigLIPConfig(
            width=w, depth=d, mlp_dim=m, num_heads=h, patch=int(patch), image_size=image_size, head_dim=head_dim
        )

    @staticmethod
    def so400m(head_dim: int = 2048) -> SigLIPConfig:
        """So400m/14 at 224 (PaliGemma / π0.5): 27 layers, width 1152, MLP 4304, 16 heads, 256 patches."""
        return SigLIPConfig(head_dim=head_dim)

    @property
    def num_patches(self) -> int:
        return (self.image_size // self.patch) ** 2


def to_unit_range(images_uint8):
    """uint8 [0, 255] -> float32 [-1, 1] (openpi `Observation.from_dict`)."""
    return images_uint8.astype(jnp.float32) / 255.0 * 2.0 - 1.0


class _MlpBlock(nn.Module):
    mlp_dim: int
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        d = x.shape[-1]
        init = nn.initializers.xavier_uniform()
        x = nn.Dense(self.mlp_dim, dtype=self.dtype, kernel_init=init, bias_init=nn.initializers.normal(1e-6))(x)
        x = nn.gelu(x)  # tanh approximation, as flax's default / big_vision
        return nn.Dense(d, dtype=self.dtype, kernel_init=init, bias_init=nn.initializers.normal(1e-6))(x)


class _EncoderBlock(nn.Module):
    mlp_dim: int
    num_heads: int
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x, _):
        y = nn.LayerNorm(dtype=self.dtype)(x)
        y = nn.MultiHeadDotProductAttention(
            num_heads=self.num_heads, kernel_init=nn.initializers.xavier_uniform(), deterministic=True, dtype=self.dtype
        )(y, y)
        x = x + y
        y = nn.LayerNorm(dtype=self.dtype)(x)
        x = x + _MlpBlock(self.mlp_dim, self.dtype, name="MlpBlock_0")(y)
        return x, None


class _Encoder(nn.Module):
    cfg: SigLIPConfig
    dtype: Dtype = jnp.float32
    unroll: int = 1
    remat: str = "none"

    @nn.compact
    def __call__(self, x):
        scan = nn.scan(
            remat_layer(_EncoderBlock, self.remat, "SigLIP"),
            variable_axes={"params": 0},
            split_rngs={"params": True},
            length=self.cfg.depth,
            unroll=scan_unroll(self.unroll, self.cfg.depth),
        )
        x, _ = scan(self.cfg.mlp_dim, self.cfg.num_heads, self.dtype, name="encoderblock")(x, None)
        return nn.LayerNorm(name="encoder_norm", dtype=self.dtype)(x)


class SigLIP(nn.Module):
    cfg: SigLIPConfig
    dtype: Dtype = jnp.float32
    unroll: int = 1  # encoder blocks per iteration of the block loop (`depth`: no loop; same parameters)
    remat: str = "none"  # per-block rematerialisation in training (`models/remat.py`; same parameters)

    @nn.compact
    def __call__(self, images_BHWC):
        """Images (B, H, W, 3) in [-1, 1] -> (tokens (B, P, head_dim or D), {'pre_logits_2d': (B, h, w, D)})."""
        c = self.cfg
        if images_BHWC.shape[1:3] != (c.image_size, c.image_size):
            raise ValueError(f"SigLIP takes {c.image_size}x{c.image_size} images, got {images_BHWC.shape[1:3]}")
        x = nn.Conv(
            c.width, (c.patch, c.patch), strides=(c.patch, c.patch), padding="VALID", name="embedding", dtype=self.dtype
        )(images_BHWC.astype(jnp.float32))
        b, h, w, d = x.shape
        x = x.reshape(b, h * w, d)
        pos = self.param("pos_embedding", nn.initializers.normal(stddev=1 / d**0.5), (1, h * w, d), jnp.float32)
        x = x + pos
        x = _Encoder(c, self.dtype, self.unroll, self.remat, name="Transformer")(x)
        extra = {"pre_logits_2d": x.reshape(b, h, w, d)}
        if c.head_dim:
            x = nn.Dense(c.head_dim, name="head", dtype=self.dtype, kernel_init=nn.initializers.zeros)(x)
        return x, extra
