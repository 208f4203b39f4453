"""The policy transformer: pre-norm blocks with FiLM / AdaLN-Zero conditioning and a KV cache.

Einsum alphabet: B batch, T query tokens, S key tokens (the cache length when cached), N heads,
H head dim, D width, F MLP hidden, L layers.

One module serves the three ways the policy runs it:

    full pass      x_BTD, mask_BTS (S = T), no cache                    training / reference
    prefill        context x_BCD into an empty preallocated cache at position 0
    decode step    the n_k tokens of scale k at cache position `pos`; keys = the whole cache, with
                   the not-yet-written tail masked out

The cache is a pair of arrays `k, v` of shape (L, B, S_max, N, H) (layer-major, because the layer
stack is an `nn.scan`: every layer parameter and cache slice has a leading depth axis). Writing a
step's keys/values is a `dynamic_update_slice` at `pos`, so one compiled program serves any
position and the whole decode loop stays inside `jit`.

Conditioning (`cond_BD`, one vector per example, e.g. the pooled instruction):

    film   h = LN(x) * (1 + gamma) + beta          (gamma, beta) = Dense(cond), zero-initialised
    adaln  h = LN'(x) * (1 + scale) + shift,  x += gate * f(h)  (AdaLN-Zero: LN' without affine,
           modulation SiLU -> Dense(6D) zero-initialised, so every block starts as the identity)
    none   h = LN(x)

Attention logits, softmax and norm statistics are float32; matmuls run in `dtype`.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import linen as nn

Dtype = Any
NEG_INF = -1e30  # finite: a fully masked row (padding) gives a uniform softmax, never NaN


def trunc_init(width: int):
    # MINT-Light: trunc-normal std sqrt(1 / (3 W)) for linear and embedding weights
    return nn.initializers.truncated_normal(stddev=(1.0 / (3.0 * width)) ** 0.5)


class Attention(nn.Module):
    num_heads: int
    head_dim: int
    width: int
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BTD, mask_BTS, cache=None, pos=None):
        init = trunc_init(self.width)
        n, h = self.num_heads, self.head_dim
        w_qkv = self.param("qkv_einsum", init, (3, self.width, n, h), jnp.float32)
        w_out = self.param("attn_vec_einsum", init, (n, h, self.width), jnp.float32)
        x = x_BTD.astype(self.dtype)
        q_BTNH, k_BTNH, v_BTNH = jnp.einsum("BTD,XDNH->XBTNH", x, w_qkv.astype(self.dtype))
        if cache is not None:
            k_cache, v_cache = cache
            k_BSNH = jax.lax.dynamic_update_slice(k_cache, k_BTNH.astype(k_cache.dtype), (0, pos, 0, 0))
            v_BSNH = jax.lax.dynamic_update_slice(v_cache, v_BTNH.astype(v_cache.dtype), (0, pos, 0, 0))
            new_cache = (k_BSNH, v_BSNH)
        else:
            k_BSNH, v_BSNH, new_cache = k_BTNH, v_BTNH, None
        logits_BNTS = jnp.einsum("BTNH,BSNH->BNTS", q_BTNH, k_BSNH.astype(self.dtype),
                                 preferred_element_type=jnp.float32) * (h ** -0.5)
        logits_BNTS = jnp.where(mask_BTS[:, None], logits_BNTS, NEG_INF)
        probs_BNTS = jax.nn.softmax(logits_BNTS, axis=-1).astype(self.dtype)
        out_BTNH = jnp.einsum("BNTS,BSNH->BTNH", probs_BNTS, v_BSNH.astype(self.dtype))
        return jnp.einsum("BTNH,NHD->BTD", out_BTNH, w_out.astype(self.dtype)), new_cache


class SwiGLU(nn.Module):
    width: int
    mlp_dim: int
    dropout: float = 0.0
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BTD, train: bool = False):
        init = trunc_init(self.width)
        w_in = self.param("gating_einsum", init, (2, self.width, self.mlp_dim), jnp.float32)
        w_out = self.param("linear", init, (self.mlp_dim, self.width), jnp.float32)
        gate_BTF, up_BTF = jnp.einsum("BTD,XDF->XBTF", x_BTD.astype(self.dtype), w_in.astype(self.dtype))
        h_BTF = nn.silu(gate_BTF) * up_BTF
        if self.dropout > 0:
            h_BTF = nn.Dropout(self.dropout)(h_BTF, deterministic=not train)
        return jnp.einsum("BTF,FD->BTD", h_BTF, w_out.astype(self.dtype))


class Block(nn.Module):
    """One pre-norm block; returns (x, new cache slice). Scanned over layers by `Transformer`."""

    width: int
    num_heads: int
    head_dim: int
    mlp_dim: int
    conditioning: str = "film"
    dropout: float = 0.0
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BTD, cond_BD, mask_BTS, cache, pos, train: bool = False):
        d = self.width
        affine = self.conditioning != "adaln"
        ln1 = nn.LayerNorm(epsilon=1e-6, use_bias=affine, use_scale=affine, dtype=jnp.float32, name="pre_attention_norm")
        ln2 = nn.LayerNorm(epsilon=1e-6, use_bias=affine, use_scale=affine, dtype=jnp.float32, name="pre_ffw_norm")
        n_mod = {"film": 4, "adaln": 6, "none": 0}[self.conditioning]
        if n_mod:
            mod = nn.Dense(n_mod * d, kernel_init=nn.initializers.zeros, name="modulation")(
                nn.silu(cond_BD.astype(jnp.float32)))
            mod = jnp.split(mod[:, None, :], n_mod, axis=-1)  # each (B, 1, D)
        if self.conditioning == "adaln":
            shift1, scale1, gate1, shift2, scale2, gate2 = mod
        elif self.conditioning == "film":
            (scale1, shift1, scale2, shift2), gate1, gate2 = mod, 1.0, 1.0
        else:
            shift1 = scale1 = shift2 = scale2 = 0.0
            gate1 = gate2 = 1.0

        h = ln1(x_BTD.astype(jnp.float32)) * (1.0 + scale1) + shift1
        a, new_cache = Attention(self.num_heads, self.head_dim, d, self.dtype, name="attn")(h, mask_BTS, cache, pos)
        if self.dropout > 0:
            a = nn.Dropout(self.dropout)(a, deterministic=not train)
        x_BTD = x_BTD + gate1 * a.astype(jnp.float32)
        h = ln2(x_BTD) * (1.0 + scale2) + shift2
        m = SwiGLU(d, self.mlp_dim, self.dropout, self.dtype, name="mlp")(h, train)
        x_BTD = x_BTD + gate2 * m.astype(jnp.float32)
        return x_BTD, new_cache


class _ScanBody(nn.Module):
    """`Block` in the (carry, xs) -> (carry, ys) form nn.scan wants: carry = x, xs = cache slice."""

    block: dict
    train: bool = False

    @nn.compact
    def __call__(self, x_BTD, cache, cond_BD, mask_BTS, pos):
        x_BTD, new_cache = Block(**self.block, name="block")(x_BTD, cond_BD, mask_BTS, cache, pos, self.train)
        return x_BTD, new_cache


class Transformer(nn.Module):
    """L scanned blocks + final norm. Parameters: `layers/block/...` with a leading (L,) axis,
    `final_norm`."""

    width: int
    depth: int
    num_heads: int
    head_dim: int
    mlp_dim: int
    conditioning: str = "film"
    dropout: float = 0.0
    dtype: Dtype = jnp.float32

    @nn.compact
    def __call__(self, x_BTD, cond_BD, mask_BTS, cache=None, pos=0, train: bool = False):
        """Returns (hidden (B, T, D) float32 after the final norm, new cache or None)."""
        block = dict(width=self.width, num_heads=self.num_heads, head_dim=self.head_dim, mlp_dim=self.mlp_dim,
                     conditioning=self.conditioning, dropout=self.dropout, dtype=self.dtype)
        scan = nn.scan(_ScanBody, variable_axes={"params": 0}, split_rngs={"params": True, "dropout": True},
                       in_axes=(0, nn.broadcast, nn.broadcast, nn.broadcast), length=self.depth)
        pos = jnp.asarray(pos, jnp.int32)
        x_BTD, new_cache = scan(block=block, train=train, name="layers")(
            x_BTD.astype(jnp.float32), cache, cond_BD, mask_BTS, pos)
        x_BTD = nn.LayerNorm(epsilon=1e-6, dtype=jnp.float32, name="final_norm")(x_BTD)
        return x_BTD, new_cache
