"""1-D conv building blocks of the SDAT encoder/decoder, channels-last `(B, L, C)`.

Module and parameter names follow the torch state_dict of MINT's release with `.<i>` folded into
`_<i>` (`encoder.down.0.block.1.conv2.weight` -> `encoder/down_0/block_1/conv2/kernel`), so weight
conversion is mechanical (`interop/sdat_torch.py`). Conv kernels are `(K, C_in/groups, C_out)`
(torch `(C_out, C_in/groups, K)` transposed); transposed-conv kernels are `(K, C_out, C_in)` (torch
`(C_in, C_out, K)` transposed the same way).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import linen as nn

Dtype = Any


def num_norm_groups(channels: int) -> int:
    """The reference's GroupNorm: 8 groups, or 1 when there are fewer than 8 channels."""
    return 1 if channels < 8 else 8


def conv_init(gain: float):
    """torch `xavier_normal_(gain)` for kernels laid out (K, in, out) or (K, out, in)."""
    return nn.initializers.variance_scaling(gain * gain, "fan_avg", "normal")


def group_norm(name: str, channels: int, dtype: Dtype):
    return nn.GroupNorm(
        num_groups=num_norm_groups(channels), epsilon=1e-6, use_fast_variance=False, dtype=dtype, name=name
    )


class Conv1d(nn.Module):
    """torch Conv1d(stride, symmetric padding, groups) on (B, L, C)."""

    features: int
    kernel_size: int = 3
    stride: int = 1
    padding: int | None = None  # default: kernel_size // 2
    groups: int = 1
    gain: float = 0.1
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        p = self.kernel_size // 2 if self.padding is None else self.padding
        c_in = x.shape[-1]
        if c_in % self.groups or self.features % self.groups:
            raise ValueError(f"{self.name}: channels {c_in} -> {self.features} not divisible by groups {self.groups}")
        kernel = self.param(
            "kernel", conv_init(self.gain), (self.kernel_size, c_in // self.groups, self.features), jnp.float32
        )
        bias = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
        y = jax.lax.conv_general_dilated(
            x.astype(self.dtype),
            kernel.astype(self.dtype),
            (self.stride,),
            [(p, p)],
            dimension_numbers=("NWC", "WIO", "NWC"),
            feature_group_count=self.groups,
        )
        return y + bias.astype(self.dtype)


class ConvTranspose1d(nn.Module):
    """torch ConvTranspose1d(k=4, stride=2, padding=1): output length 2L."""

    features: int
    kernel_size: int = 4
    stride: int = 2
    padding: int = 1
    gain: float = 0.1
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        c_in = x.shape[-1]
        kernel = self.param(
            "kernel", conv_init(self.gain), (self.kernel_size, self.features, c_in), jnp.float32
        )  # (K, O, I)
        bias = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
        # transposed conv = dilated-input conv with the flipped kernel, as (K, I, O)
        k_wio = kernel[::-1].transpose(0, 2, 1)
        q = self.kernel_size - 1 - self.padding
        y = jax.lax.conv_general_dilated(
            x.astype(self.dtype),
            k_wio.astype(self.dtype),
            (1,),
            [(q, q)],
            lhs_dilation=(self.stride,),
            dimension_numbers=("NWC", "WIO", "NWC"),
        )
        return y + bias.astype(self.dtype)


class ResnetBlock(nn.Module):
    """GN-SiLU-conv-GN-SiLU-dropout-conv + (1x1 conv) shortcut; `groups` > 1 = GroupedResnetBlock."""

    features: int
    groups: int = 1
    dropout: float = 0.0
    dtype: Dtype = jnp.float32
    gain: float = 0.1  # xavier-normal gain of the convs (SDATConfig.init_gain)

    @nn.compact
    def __call__(self, x, train: bool = False):
        c_in = x.shape[-1]
        h = nn.silu(group_norm("norm1", c_in, self.dtype)(x))
        h = Conv1d(self.features, 3, groups=self.groups, gain=self.gain, dtype=self.dtype, name="conv1")(h)
        h = nn.silu(group_norm("norm2", self.features, self.dtype)(h))
        if self.dropout > 1e-6:
            h = nn.Dropout(self.dropout)(h, deterministic=not train)
        h = Conv1d(self.features, 3, groups=self.groups, gain=self.gain, dtype=self.dtype, name="conv2")(h)
        if c_in != self.features:
            x = Conv1d(
                self.features, 1, padding=0, groups=self.groups, gain=self.gain, dtype=self.dtype, name="nin_shortcut"
            )(x)
        return x + h


class AttnBlock(nn.Module):
    """Single-head *linear* attention: softmax over time on keys only, no softmax over queries."""

    dtype: Dtype = jnp.float32
    gain: float = 0.1

    @nn.compact
    def __call__(self, x):
        c = x.shape[-1]
        qkv = Conv1d(3 * c, 1, padding=0, gain=self.gain, dtype=self.dtype, name="qkv")(
            group_norm("norm", c, self.dtype)(x)
        )
        q, k, v = jnp.split(qkv, 3, axis=-1)  # (B, L, C) each
        q = q * (c**-0.5)
        k = jax.nn.softmax(k.astype(jnp.float32), axis=1).astype(self.dtype)
        # q (k^T v) computed as (q k^T) v: the same function, but an (L, L) score matrix per chunk
        # instead of a (C, C) context (L = 4 frames where C = 384 channels in the released model)
        scores = jnp.einsum("bld,bmd->blm", q, k)
        out = jnp.einsum("blm,bme->ble", scores, v)
        return x + Conv1d(c, 1, padding=0, gain=self.gain, dtype=self.dtype, name="proj_out")(out)


class Downsample(nn.Module):
    """Dense Conv1d(k3, s2, p1): L -> L/2 (dense even inside grouped levels, as the reference)."""

    dtype: Dtype = jnp.float32
    gain: float = 0.1

    @nn.compact
    def __call__(self, x):
        return Conv1d(x.shape[-1], 3, stride=2, padding=1, gain=self.gain, dtype=self.dtype, name="conv")(x)


class Upsample(nn.Module):
    """ConvTranspose1d(k4, s2, p1): L -> 2L."""

    dtype: Dtype = jnp.float32
    gain: float = 0.1

    @nn.compact
    def __call__(self, x):
        return ConvTranspose1d(x.shape[-1], gain=self.gain, dtype=self.dtype, name="conv")(x)
