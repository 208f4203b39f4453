"""A small conv image encoder trained from scratch: (B, H, W, 3) uint8 -> (B, H/p * W/p, C) tokens.

log2(p) stride-2 stages of [3x3 conv stride 2 -> GroupNorm -> SiLU -> 3x3 conv -> GroupNorm -> SiLU],
channels doubling up to `width`; the last feature map is flattened row-major into tokens. Pixels are
scaled to [-1, 1] first. It is the default vision encoder, so every preset runs without downloaded
weights; the frozen SigLIP / DINOv2 encoders of the paper are the alternatives.
"""

from __future__ import annotations

import math
from typing import Any

import jax.numpy as jnp
from flax import linen as nn

Dtype = Any


class SmallConvEncoder(nn.Module):
    patch: int = 16
    width: int = 256
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, images_BHWC):
        stages = int(math.log2(self.patch))
        x = images_BHWC.astype(jnp.float32) * (2.0 / 255.0) - 1.0
        for i in range(stages):
            c = max(self.width // 2 ** (stages - 1 - i), 16)
            g = 8 if c % 8 == 0 else 1
            x = nn.Conv(c, (3, 3), strides=(2, 2), padding="SAME", dtype=self.dtype, name=f"down_{i}")(x)
            x = nn.silu(nn.GroupNorm(g, dtype=jnp.float32, name=f"norm_{i}a")(x))
            x = nn.Conv(c, (3, 3), padding="SAME", dtype=self.dtype, name=f"conv_{i}")(x)
            x = nn.silu(nn.GroupNorm(g, dtype=jnp.float32, name=f"norm_{i}b")(x))
        b, h, w, c = x.shape
        return x.reshape(b, h * w, c)
