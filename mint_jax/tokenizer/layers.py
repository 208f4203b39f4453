"""1-D conv building blocks of the SDAT encoder/decoder, channels-last `(B, L, C)`.

Module and parameter names follow the torch state_dict of MINT's release with `.<i>` folded into
`_<i>` (`encoder.down.0.block.1.conv2.weight` -> `encoder/down_0/block_1/conv2/kernel`), so weight
conversion is mechanical (`interop/sdat_torch.py`). Conv kernels are `(K, C_in/groups, C_out)`
(torch `(C_out, C_in/groups, K)` transposed); transposed-conv kernels are `(K, C_out, C_in)` (torch
`(C_in, C_out, K)` transposed the same way).

`LayerImpl` picks how the layers compute (issue 29, throughput on accelerators); every choice has the same
parameters and computes the same function, up to float rounding (tests/test_sdat_fast_paths.py):

    conv  'lax'        `lax.conv_general_dilated` (cuDNN on GPU), grouped convs as feature groups (default)
          'lax_dense'  the same convolution with a grouped kernel as one block-diagonal dense kernel
          'im2col'     the K shifted (strided) copies of the input side by side, one matmul (B*L, K*C_in) x
                       (K*C_in, C_out); the transposed conv by phases (its two output phases from the 3 shifts
                       of the input, no multiplies by inserted zeros)
          'shift'      one matmul (B*L, C_in) x (C_in, K*C_out) of the unshifted input, then the K shifted
                       partial outputs summed (the transposed conv likewise, by phases)
          grouped convs are block-diagonal dense in 'lax_dense', 'im2col' and 'shift' (the zeros add exact 0)
    norm  'flax'       flax's GroupNorm: mean, then the variance of x - mean (two passes over x; default)
          'onepass'    mean and variance from one pass (sums of d and d^2, d = x minus the group's first
                       element, f32 statistics: the shift keeps E[d^2] - E[d]^2 from cancelling)
    attn  'einsum'     the linear attention's (L, L) scores and output as batched matmuls (default)
          'reduce'     the same contractions as broadcast multiplies and sums (elementwise fusions)
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import linen as nn

Dtype = Any

CONV_IMPLS = ("lax", "lax_dense", "im2col", "shift")
NORM_IMPLS = ("flax", "onepass")
ATTN_IMPLS = ("einsum", "reduce")


@dataclasses.dataclass(frozen=True)
class LayerImpl:
    """How the conv / GroupNorm / attention layers compute (module docstring); the default is the original."""

    conv: str = "lax"
    norm: str = "flax"
    attn: str = "einsum"

    def __post_init__(self):
        for field, allowed in (("conv", CONV_IMPLS), ("norm", NORM_IMPLS), ("attn", ATTN_IMPLS)):
            if getattr(self, field) not in allowed:
                raise ValueError(f"LayerImpl.{field} must be one of {allowed}, got {getattr(self, field)!r}")

    @staticmethod
    def parse(spec: str) -> LayerImpl:
        """'conv=shift,norm=onepass' (any subset; '' or 'default' = the original paths, `LayerImpl()`;
        'auto' = `default_impl()`, what `SDAT` uses on this backend)."""
        if spec.strip() == "auto":
            return default_impl()
        kw = {}
        for part in spec.replace(" ", "").split(","):
            if part in ("", "default", "base"):
                continue
            key, sep, value = part.partition("=")
            if not sep or key not in ("conv", "norm", "attn"):
                raise ValueError(f"bad LayerImpl spec {spec!r}: want conv=..,norm=..,attn=..")
            kw[key] = value
        return LayerImpl(**kw)

    def spec(self) -> str:
        return f"conv={self.conv},norm={self.norm},attn={self.attn}"


# measured on an H200 (jax 0.11.2, 2026-12-24, benchmarks/README.md): the released SDAT's bf16 round trip at batch
# 65,536 in 40.9 ms instead of 57.9 (cuDNN's grouped convs were the slow part, the batched 4 x 4 attention products
# the next); on the CPU the original paths stay (the release parity tests run them)
ACCELERATOR_IMPL = LayerImpl(conv="lax_dense", attn="reduce")


def default_impl(backend: str | None = None) -> LayerImpl:
    """The paths `SDAT(impl=None)` takes: `ACCELERATOR_IMPL` on GPUs / TPUs, the original `LayerImpl()` on the
    CPU (`backend` defaults to jax's default backend)."""
    return LayerImpl() if (backend or jax.default_backend()) == "cpu" else ACCELERATOR_IMPL


# the tokenizer's train step on the CPU (2-core Zen 5 EPYC, jax 0.10.2, `sdat_sim` at batch 64, timed alternately in
# one process, 2026-12-25): 39.2 ms per step against 43.1 with the original grouped convs (32.0 / 40.1 in another
# run); `attn=reduce` 57 ms and the one-pass GroupNorm 47.7 ms there are slower, so they stay off on the CPU
CPU_TRAINING_IMPL = LayerImpl(conv="lax_dense")


def training_impl(backend: str | None = None) -> LayerImpl:
    """The paths the tokenizer's train step computes with (`train/tokenizer.py`): `CPU_TRAINING_IMPL` on the CPU,
    `ACCELERATOR_IMPL` elsewhere. The same parameters and function as `default_impl`, so a checkpoint trained
    either way loads and runs on any path; only the float rounding of training differs."""
    return CPU_TRAINING_IMPL if (backend or jax.default_backend()) == "cpu" else ACCELERATOR_IMPL


def num_norm_groups(channels: int) -> int:
    """The reference's GroupNorm: 8 groups, or 1 when there are fewer than 8 channels."""
    return 1 if channels < 8 else 8


def conv_init(gain: float):
    """torch `xavier_normal_(gain)` for kernels laid out (K, in, out) or (K, out, in)."""
    return nn.initializers.variance_scaling(gain * gain, "fan_avg", "normal")


def group_norm(name: str, channels: int, dtype: Dtype, impl: str = "flax"):
    if impl == "onepass":
        return OnePassGroupNorm(num_groups=num_norm_groups(channels), epsilon=1e-6, dtype=dtype, name=name)
    return nn.GroupNorm(
        num_groups=num_norm_groups(channels), epsilon=1e-6, use_fast_variance=False, dtype=dtype, name=name
    )


class OnePassGroupNorm(nn.Module):
    """nn.GroupNorm over (B, L, C) (the same `scale` / `bias` parameters), statistics in one pass over x:
    with d = x - x[:, 0, first channel of the group] (a per-group shift, so that no cancellation comes from a
    large mean), mean = x0 + E[d] and var = max(E[d^2] - E[d]^2, 0), in f32; the output in `dtype`."""

    num_groups: int
    epsilon: float = 1e-6
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x):
        b, length, c = x.shape
        g = self.num_groups
        scale = self.param("scale", nn.initializers.ones, (c,), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros, (c,), jnp.float32)
        xg = x.astype(jnp.float32).reshape(b, length, g, c // g)
        shift = xg[:, :1, :, :1]
        d = xg - shift
        m1 = jnp.mean(d, axis=(1, 3), keepdims=True)
        m2 = jnp.mean(d * d, axis=(1, 3), keepdims=True)
        var = jnp.maximum(m2 - m1 * m1, 0.0)
        y = (d - m1) * jax.lax.rsqrt(var + self.epsilon)
        return (y.reshape(b, length, c) * scale + bias).astype(self.dtype)


def _block_diagonal(kernel, groups: int):
    """Grouped conv kernel (K, C_in/g, C_out) -> the dense (K, C_in, C_out) one with g diagonal blocks."""
    if groups == 1:
        return kernel
    k, cig, cout = kernel.shape
    cog = cout // groups
    blocks = kernel.reshape(k, 1, cig, groups, cog)  # [k, -, i, h, o]
    eye = jnp.eye(groups, dtype=kernel.dtype).reshape(1, groups, 1, groups, 1)  # [-, g, -, h, -]
    return (blocks * eye).reshape(k, groups * cig, cout)  # dense[k, g*cig + i, h*cog + o], 0 unless g == h


def conv1d(x, kernel, *, stride: int, padding: int, groups: int, impl: str):
    """torch Conv1d (no bias) on (B, L, C_in) with a (K, C_in/groups, C_out) kernel, computed as `impl` says."""
    if impl == "lax":
        return jax.lax.conv_general_dilated(
            x, kernel, (stride,), [(padding, padding)], dimension_numbers=("NWC", "WIO", "NWC"),
            feature_group_count=groups,
        )  # fmt: skip
    w = _block_diagonal(kernel, groups)  # (K, C_in, C_out)
    if impl == "lax_dense":
        return jax.lax.conv_general_dilated(
            x, w, (stride,), [(padding, padding)], dimension_numbers=("NWC", "WIO", "NWC")
        )
    k, length = w.shape[0], x.shape[1]
    out_len = (length + 2 * padding - k) // stride + 1
    if k == 1 and padding == 0:
        return jnp.einsum("blc,co->blo", x[:, ::stride] if stride > 1 else x, w[0])
    span = stride * (out_len - 1) + 1
    if impl == "im2col":
        xp = jnp.pad(x, ((0, 0), (padding, padding), (0, 0)))
        cols = jnp.stack([xp[:, j : j + span : stride] for j in range(k)], axis=2)  # (B, L_out, K, C_in)
        return jnp.einsum("blkc,kco->blo", cols, w)
    if impl == "shift":
        y = jnp.einsum("blc,kco->blko", x, w)  # every tap of every input frame
        yp = jnp.pad(y, ((0, 0), (padding, padding), (0, 0), (0, 0)))
        out = yp[:, 0:span:stride, 0]
        for j in range(1, k):
            out = out + yp[:, j : j + span : stride, j]
        return out
    raise ValueError(f"unknown conv impl {impl!r}")


def conv_transpose1d(x, kernel, *, stride: int, padding: int, impl: str):
    """torch ConvTranspose1d (no bias) on (B, L, C_in) with a (K, C_out, C_in) kernel."""
    k = kernel.shape[0]
    length = x.shape[1]
    out_len = (length - 1) * stride - 2 * padding + k
    if impl in ("lax", "lax_dense") or out_len != stride * length:
        # transposed conv = dilated-input conv with the flipped kernel, as (K, I, O)
        k_wio = kernel[::-1].transpose(0, 2, 1)
        q = k - 1 - padding
        return jax.lax.conv_general_dilated(
            x, k_wio, (1,), [(q, q)], lhs_dilation=(stride,), dimension_numbers=("NWC", "WIO", "NWC")
        )
    # by phases: output t = stride * m + r gets x[i] @ kernel[j]^T for t = stride * i + j - padding,
    # i.e. tap j = r + padding - stride * d of input frame i = m + d
    taps = {}  # d -> [(r, j)]
    for r in range(stride):
        for j in range(k):
            if (r + padding - j) % stride == 0:
                taps.setdefault((r + padding - j) // stride, []).append((r, j))
    ds = sorted(taps)
    lo, hi = max(0, -ds[0]), max(0, ds[-1])
    b, _, c_in = x.shape
    c_out = kernel.shape[1]
    if impl == "im2col":
        # W[d, :, r, :] = kernel[j]^T where tap j serves phase r from shift d, else 0
        w = jnp.zeros((len(ds), c_in, stride, c_out), kernel.dtype)
        for n, d in enumerate(ds):
            for r, j in taps[d]:
                w = w.at[n, :, r, :].set(kernel[j].T)
        xp = jnp.pad(x, ((0, 0), (lo, hi), (0, 0)))
        cols = jnp.stack([xp[:, lo + d : lo + d + length] for d in ds], axis=2)  # (B, L, n_shifts, C_in)
        y = jnp.einsum("bldc,dcro->blro", cols, w)
        return y.reshape(b, stride * length, c_out)
    if impl == "shift":
        y = jnp.einsum("blc,koc->blko", x, kernel)  # (B, L, K, C_out): x[i] @ kernel[j]^T
        yp = jnp.pad(y, ((0, 0), (lo, hi), (0, 0), (0, 0)))
        phases = [None] * stride
        for d in ds:
            for r, j in taps[d]:
                part = yp[:, lo + d : lo + d + length, j]
                phases[r] = part if phases[r] is None else phases[r] + part
        zero = jnp.zeros((b, length, c_out), y.dtype)
        return jnp.stack([zero if p is None else p for p in phases], axis=2).reshape(b, stride * length, c_out)
    raise ValueError(f"unknown conv impl {impl!r}")


class Conv1d(nn.Module):
    """torch Conv1d(stride, symmetric padding, groups) on (B, L, C)."""

    features: int
    kernel_size: int = 3
    stride: int = 1
    padding: int | None = None  # default: kernel_size // 2
    groups: int = 1
    gain: float = 0.1
    dtype: Dtype = jnp.float32
    impl: str = "lax"  # LayerImpl.conv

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
        y = conv1d(
            x.astype(self.dtype),
            kernel.astype(self.dtype),
            stride=self.stride,
            padding=p,
            groups=self.groups,
            impl=self.impl,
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
    impl: str = "lax"  # LayerImpl.conv

    @nn.compact
    def __call__(self, x):
        c_in = x.shape[-1]
        kernel = self.param(
            "kernel", conv_init(self.gain), (self.kernel_size, self.features, c_in), jnp.float32
        )  # (K, O, I)
        bias = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
        y = conv_transpose1d(
            x.astype(self.dtype), kernel.astype(self.dtype), stride=self.stride, padding=self.padding, impl=self.impl
        )
        return y + bias.astype(self.dtype)


class ResnetBlock(nn.Module):
    """GN-SiLU-conv-GN-SiLU-dropout-conv + (1x1 conv) shortcut; `groups` > 1 = GroupedResnetBlock."""

    features: int
    groups: int = 1
    dropout: float = 0.0
    dtype: Dtype = jnp.float32
    gain: float = 0.1  # xavier-normal gain of the convs (SDATConfig.init_gain)
    impl: LayerImpl = LayerImpl()

    @nn.compact
    def __call__(self, x, train: bool = False):
        c_in = x.shape[-1]
        conv = dict(groups=self.groups, gain=self.gain, dtype=self.dtype, impl=self.impl.conv)
        h = nn.silu(group_norm("norm1", c_in, self.dtype, self.impl.norm)(x))
        h = Conv1d(self.features, 3, **conv, name="conv1")(h)
        h = nn.silu(group_norm("norm2", self.features, self.dtype, self.impl.norm)(h))
        if self.dropout > 1e-6:
            h = nn.Dropout(self.dropout)(h, deterministic=not train)
        h = Conv1d(self.features, 3, **conv, name="conv2")(h)
        if c_in != self.features:
            x = Conv1d(self.features, 1, padding=0, **conv, name="nin_shortcut")(x)
        return x + h


class AttnBlock(nn.Module):
    """Single-head *linear* attention: softmax over time on keys only, no softmax over queries."""

    dtype: Dtype = jnp.float32
    gain: float = 0.1
    impl: LayerImpl = LayerImpl()

    @nn.compact
    def __call__(self, x):
        c = x.shape[-1]
        conv = dict(padding=0, gain=self.gain, dtype=self.dtype, impl=self.impl.conv)
        qkv = Conv1d(3 * c, 1, **conv, name="qkv")(group_norm("norm", c, self.dtype, self.impl.norm)(x))
        q, k, v = jnp.split(qkv, 3, axis=-1)  # (B, L, C) each
        q = q * (c**-0.5)
        k = jax.nn.softmax(k.astype(jnp.float32), axis=1).astype(self.dtype)
        # q (k^T v) computed as (q k^T) v: the same function, but an (L, L) score matrix per chunk
        # instead of a (C, C) context (L = 4 frames where C = 384 channels in the released model)
        if self.impl.attn == "reduce":
            scores = jnp.sum(q[:, :, None, :] * k[:, None, :, :], axis=-1)
            out = jnp.sum(scores[..., None] * v[:, None, :, :], axis=2)
        else:
            scores = jnp.einsum("bld,bmd->blm", q, k)
            out = jnp.einsum("blm,bme->ble", scores, v)
        return x + Conv1d(c, 1, **conv, name="proj_out")(out)


class Downsample(nn.Module):
    """Dense Conv1d(k3, s2, p1): L -> L/2 (dense even inside grouped levels, as the reference)."""

    dtype: Dtype = jnp.float32
    gain: float = 0.1
    impl: LayerImpl = LayerImpl()

    @nn.compact
    def __call__(self, x):
        return Conv1d(
            x.shape[-1], 3, stride=2, padding=1, gain=self.gain, dtype=self.dtype, impl=self.impl.conv, name="conv"
        )(x)


class Upsample(nn.Module):
    """ConvTranspose1d(k4, s2, p1): L -> 2L."""

    dtype: Dtype = jnp.float32
    gain: float = 0.1
    impl: LayerImpl = LayerImpl()

    @nn.compact
    def __call__(self, x):
        return ConvTranspose1d(x.shape[-1], gain=self.gain, dtype=self.dtype, impl=self.impl.conv, name="conv")(x)
