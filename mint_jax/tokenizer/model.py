"""SDAT: patchwise embedding -> 1-D CNN encoder -> multi-scale residual VQ -> decoder -> heads.

Shapes (channels-last): actions `a` (B, H, D); latent `f`, `f_hat_k` (B, L, C) with L = H / 2^(levels-1);
tokens `idx_k` (B, n_k) int32; raw reconstruction `x` (B, H, O) = [continuous dims in branch order,
2 logits per gripper] (reference 7-D: [pos3, rot3, logit0, logit1]).

    f = quant_conv(encoder(embed(a)))                          r_0 = sg(f), f_hat_0 = 0
    k = 1..K:  u_k = AREA_{n_k}(r_{k-1}) (k < K) | r_{K-1}     idx_k = NN(u_k, E)
               h_k = phi_k(LINEAR_L(E[idx_k])) (k < K) | phi_K(E[idx_K])
               f_hat_k = f_hat_{k-1} + h_k;   r_k = r_{k-1} - h_k
    x_k = heads(decoder(post_quant_conv(f_hat_k + f - sg(f))))     (partials; f_hat_k not detached)
    x   = heads(decoder(post_quant_conv(sg(f_hat_K) + f - sg(f)))) (straight-through final)

Use `SDAT(cfg).apply({'params': p}, a, method=...)` with `encode`, `decode_indices`,
`teacher_forcing_inputs`, `partial_reconstructions`, or `__call__` (the training forward).
`SDAT(cfg, dtype, impl=LayerImpl(...))` picks how the convs, GroupNorms and attention compute (layers.py); the
parameters and the function are the same for every choice. The default (`impl=None`) is the original paths on the
CPU and `layers.ACCELERATOR_IMPL` (block-diagonal dense convs, attention as reductions) on accelerators.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import linen as nn

from mint_jax import spectral
from mint_jax.tokenizer.config import SDATConfig
from mint_jax.tokenizer.layers import (
    AttnBlock,
    Conv1d,
    Downsample,
    LayerImpl,
    ResnetBlock,
    Upsample,
    default_impl,
    group_norm,
)

sg = jax.lax.stop_gradient
Dtype = Any


def _gelu(x):
    return jax.nn.gelu(x, approximate=False)  # the reference uses exact erf GELU


def branch_names(cfg: SDATConfig) -> list[str]:
    """Patchwise branch names: the continuous groups, then 'grip' (or grip, grip1, ...)."""
    g = len(cfg.layout.grippers)
    return [n for n, _ in cfg.layout.groups] + (["grip"] if g == 1 else [f"grip{i}" for i in range(g)])


def gripper_class(a, cfg: SDATConfig):
    """(B, H, D) actions -> (B, H, G) int32 gripper classes (value > threshold -> 1)."""
    g = np.asarray(cfg.layout.grippers, np.int32)  # int even when empty (a layout without grippers)
    return (a[..., g] > cfg.layout.gripper_threshold).astype(jnp.int32)


class PatchwiseEmbed(nn.Module):
    """Per-branch embedding: Linear-GELU-LayerNorm-Dropout-Linear per continuous group,
    Embedding(2, d) per gripper; concatenated in branch order -> (B, H, branches * d)."""

    cfg: SDATConfig

    @nn.compact
    def __call__(self, a, train: bool = False):
        cfg, d = self.cfg, self.cfg.d_embed
        init = nn.initializers.xavier_uniform()
        outs = []
        for name, dims in cfg.layout.groups:
            h = nn.Dense(d, kernel_init=init, name=f"{name}_embed_0")(a[..., np.asarray(dims)])
            h = _gelu(h)
            if cfg.embed_norm == "layer":
                h = nn.LayerNorm(epsilon=1e-5, use_fast_variance=False, name=f"{name}_embed_2")(h)
            if cfg.dropout > 1e-6:
                h = nn.Dropout(cfg.dropout)(h, deterministic=not train)
            outs.append(nn.Dense(d, kernel_init=init, name=f"{name}_embed_4")(h))
        cls = gripper_class(a, cfg)
        for i, name in enumerate(branch_names(cfg)[len(cfg.layout.groups) :]):
            emb = nn.Embed(2, d, embedding_init=nn.initializers.normal(0.02), name=f"{name}_embed")
            outs.append(emb(cls[..., i]))
        return jnp.concatenate(outs, axis=-1)


class PatchwiseProj(nn.Module):
    """Per-branch heads on channel slices: Linear-GELU-Dropout-Linear(|group|) per continuous group,
    Linear(d, d/2)-GELU-Dropout(p/2)-Linear(2) logits per gripper."""

    cfg: SDATConfig

    @nn.compact
    def __call__(self, z, train: bool = False):
        cfg, d = self.cfg, self.cfg.d_embed
        init = nn.initializers.xavier_uniform()
        names = branch_names(cfg)
        outs = []
        for b, name in enumerate(names):
            zb = z[..., b * d : (b + 1) * d].astype(jnp.float32)
            grip = b >= len(cfg.layout.groups)
            width, out, rate = (
                (d // 2, 2, cfg.dropout * 0.5) if grip else (d, len(cfg.layout.groups[b][1]), cfg.dropout)
            )
            h = _gelu(nn.Dense(width, kernel_init=init, name=f"{name}_head_0")(zb))
            if cfg.dropout > 1e-6:
                h = nn.Dropout(rate)(h, deterministic=not train)
            outs.append(nn.Dense(out, kernel_init=init, name=f"{name}_head_3")(h))
        return jnp.concatenate(outs, axis=-1)


class _Level(nn.Module):
    """One encoder/decoder resolution level: resnet blocks (+ linear attention on the last level)."""

    features: int
    num_blocks: int
    groups: int
    attn: bool
    dropout: float
    resample: str | None  # 'down' | 'up' | None
    dtype: Dtype = jnp.float32
    gain: float = 0.1
    impl: LayerImpl = LayerImpl()

    @nn.compact
    def __call__(self, h, train: bool = False):
        kw = dict(dtype=self.dtype, gain=self.gain, impl=self.impl)
        for j in range(self.num_blocks):
            h = ResnetBlock(self.features, groups=self.groups, dropout=self.dropout, **kw, name=f"block_{j}")(h, train)
            if self.attn:
                h = AttnBlock(**kw, name=f"attn_{j}")(h)
        if self.resample == "down":
            h = Downsample(**kw, name="downsample")(h)
        elif self.resample == "up":
            h = Upsample(**kw, name="upsample")(h)
        return h


class _Mid(nn.Module):
    dropout: float
    dtype: Dtype = jnp.float32
    gain: float = 0.1
    impl: LayerImpl = LayerImpl()

    @nn.compact
    def __call__(self, h, train: bool = False):
        c = h.shape[-1]
        kw = dict(dtype=self.dtype, gain=self.gain, impl=self.impl)
        h = ResnetBlock(c, dropout=self.dropout, **kw, name="block_1")(h, train)
        h = AttnBlock(**kw, name="attn_1")(h)
        return ResnetBlock(c, dropout=self.dropout, **kw, name="block_2")(h, train)


def _level_groups(cfg: SDATConfig, level: int) -> int:
    return cfg.layout.num_branches if cfg.patchwise and level < cfg.grouped_depth else 1


class Encoder(nn.Module):
    cfg: SDATConfig
    dtype: Dtype = jnp.float32
    impl: LayerImpl = LayerImpl()

    @nn.compact
    def __call__(self, x, train: bool = False):
        cfg, n = self.cfg, len(self.cfg.ch_mult)
        g, ci, ni = cfg.init_gain, self.impl.conv, self.impl.norm
        groups_in = cfg.layout.num_branches if cfg.patchwise else 1
        h = Conv1d(cfg.ch, 3, groups=groups_in, gain=g, dtype=self.dtype, impl=ci, name="conv_in")(x)
        for i, m in enumerate(cfg.ch_mult):
            h = _Level(
                cfg.ch * m,
                cfg.num_res_blocks,
                _level_groups(cfg, i),
                attn=i == n - 1,
                dropout=cfg.dropout,
                resample="down" if i != n - 1 else None,
                dtype=self.dtype,
                gain=g,
                impl=self.impl,
                name=f"down_{i}",
            )(h, train)
        h = _Mid(cfg.dropout, dtype=self.dtype, gain=g, impl=self.impl, name="mid")(h, train)
        h = nn.silu(group_norm("norm_out", h.shape[-1], self.dtype, ni)(h))
        return Conv1d(cfg.code_dim, 3, gain=g, dtype=self.dtype, impl=ci, name="conv_out")(h)


class Decoder(nn.Module):
    cfg: SDATConfig
    dtype: Dtype = jnp.float32
    impl: LayerImpl = LayerImpl()

    @nn.compact
    def __call__(self, z, train: bool = False):
        cfg, n = self.cfg, len(self.cfg.ch_mult)
        g, ci, ni = cfg.init_gain, self.impl.conv, self.impl.norm
        h = Conv1d(cfg.ch * cfg.ch_mult[-1], 3, gain=g, dtype=self.dtype, impl=ci, name="conv_in")(z)
        h = _Mid(cfg.dropout, dtype=self.dtype, gain=g, impl=self.impl, name="mid")(h, train)
        for i in reversed(range(n)):
            h = _Level(
                cfg.ch * cfg.ch_mult[i],
                cfg.num_res_blocks + 1,
                _level_groups(cfg, i),
                attn=i == n - 1,
                dropout=cfg.dropout,
                resample="up" if i != 0 else None,
                dtype=self.dtype,
                gain=g,
                impl=self.impl,
                name=f"up_{i}",
            )(h, train)
        h = nn.silu(group_norm("norm_out", h.shape[-1], self.dtype, ni)(h))
        if cfg.patchwise:
            out, groups = cfg.layout.num_branches * cfg.d_embed, cfg.layout.num_branches
        else:
            out, groups = cfg.action_dim, 1
        return Conv1d(out, 3, groups=groups, gain=g, dtype=self.dtype, impl=ci, name="conv_out")(h)


class Phi(Conv1d):
    """phi(x) = (1 - rho) x + rho conv(x), a k3 conv on the latent (its own kernel/bias)."""

    rho: float = 0.5

    def __call__(self, x):
        return x * (1.0 - self.rho) + super().__call__(x) * self.rho


def nearest_code(u, codebook, distance: str):
    """(N, C) queries, (V, C) codebook -> (N,) int32 nearest code (searched on stop-gradient copies).

    cosine: argmax of normalised dot products (`x / max(|x|, 1e-12)`, as torch F.normalize);
    l2: argmin of |u|^2 + |e|^2 - 2 u.e."""
    u, e = sg(u).astype(jnp.float32), sg(codebook).astype(jnp.float32)
    hi = jax.lax.Precision.HIGHEST
    if distance == "cosine":
        un = u / jnp.maximum(jnp.linalg.norm(u, axis=-1, keepdims=True), 1e-12)
        en = e / jnp.maximum(jnp.linalg.norm(e, axis=-1, keepdims=True), 1e-12)
        return jnp.argmax(jnp.matmul(un, en.T, precision=hi), axis=-1).astype(jnp.int32)
    d = jnp.sum(u * u, -1, keepdims=True) + jnp.sum(e * e, -1)[None] - 2.0 * jnp.matmul(u, e.T, precision=hi)
    return jnp.argmin(d, axis=-1).astype(jnp.int32)


def _resample(matrix: np.ndarray, x):
    """(n_out, n_in) constant matrix along the time axis of (B, n_in, C)."""
    return jnp.einsum("ot,btc->boc", jnp.asarray(matrix, x.dtype), x, precision=jax.lax.Precision.HIGHEST)


class Quantizer(nn.Module):
    """Multi-scale residual quantizer with one shared codebook `embedding` (V, C) and K phis."""

    cfg: SDATConfig
    conv_impl: str = "lax"  # LayerImpl.conv of the phis

    def setup(self):
        cfg = self.cfg
        bound = cfg.code_dim**-0.5 / 36.0  # reference init_vocab(vocab_init=-1)
        self.embedding = self.param("embedding", nn.initializers.uniform(2 * bound), (cfg.codebook_size, cfg.code_dim))
        self.phis = [
            Phi(
                cfg.code_dim,
                3,
                gain=cfg.init_gain,
                rho=abs(cfg.quant_resi),
                impl=self.conv_impl,
                name=f"quant_resi_{i}",
            )
            for i in range(cfg.phi_count)
        ]

    def codebook(self):
        # reference mode: learned by gradient; paper mode: updated by EMA outside the optimizer
        e = self.embedding
        return sg(e) if self.cfg.codebook_mode == "paper" else e

    def phi(self, k: int, h):
        return self.phis[self.cfg.phi_index(k)](h) if self.phis else h

    def lift(self, k: int, e_bnc):
        """Scale-k code embeddings (B, n_k, C) -> h_k (B, L, C): linear upsample (not at the last scale), phi_k."""
        cfg = self.cfg
        if k < cfg.num_scales - 1:
            e_bnc = _resample(spectral.linear_matrix(cfg.latent_len, cfg.scales[k]), e_bnc)
        return self.phi(k, e_bnc)

    def __call__(self, f):
        """Quantise f (B, L, C). Returns dict: idx [K x (B, n_k)], rest_down [K], fhat [K] (with
        gradients to codebook/phi), vq_loss, partial_inputs [K] (f_hat_k + f - sg f), st (sg(f_hat_K) + f - sg f)."""
        cfg = self.cfg
        f = f.astype(jnp.float32)
        f_ng = sg(f)
        rest, fhat = f_ng, jnp.zeros_like(f)
        E = self.codebook()
        out = {"idx": [], "rest_down": [], "fhat": [], "partial_inputs": []}
        vq = 0.0
        for k, n in enumerate(cfg.scales):
            u = _resample(spectral.area_matrix(n, cfg.latent_len), rest) if k < cfg.num_scales - 1 else rest
            b = u.shape[0]
            idx = nearest_code(u.reshape(-1, cfg.code_dim), E, cfg.distance).reshape(b, n)
            h = self.lift(k, E[idx])
            fhat = fhat + h
            rest = rest - h
            vq = vq + cfg.beta * jnp.mean(jnp.square(sg(fhat) - f)) + jnp.mean(jnp.square(fhat - f_ng))
            out["idx"].append(idx)
            out["rest_down"].append(u)
            out["fhat"].append(fhat)
            out["partial_inputs"].append(fhat + (f - f_ng))
        out["vq_loss"] = vq / cfg.num_scales
        out["st"] = sg(fhat) + (f - f_ng)
        return out

    def indices_to_fhat(self, idx_list):
        """[K x (B, n_k)] indices -> cumulative f_hat_k list [K x (B, L, C)]."""
        E = self.embedding
        fhat, outs = 0.0, []
        for k, idx in enumerate(idx_list):
            fhat = fhat + self.lift(k, E[idx])
            outs.append(fhat)
        return outs

    def accumulate(self, k: int, fhat, idx_k):
        """One step of `indices_to_fhat`: f_hat_k = f_hat_{k-1} + lift_k(E[idx_k]) (0-based k;
        `fhat` may be 0.0 at k = 0). What autoregressive decoding runs after sampling scale k."""
        return fhat + self.lift(k, self.embedding[idx_k])

    def scale_input(self, k: int, fhat):
        """The input of scale k + 1 (0-based k < K-1): AREA_{n_{k+1}}(f_hat_k) -> (B, n_{k+1}, C)."""
        cfg = self.cfg
        return _resample(spectral.area_matrix(cfg.scales[k + 1], cfg.latent_len), fhat)

    def next_scale_inputs(self, idx_list):
        """Teacher-forcing inputs for scales 2..K: AREA_{n_{k+1}}(f_hat_k), concatenated -> (B, sum n_2..n_K, C)."""
        cfg = self.cfg
        fhats = self.indices_to_fhat(idx_list[:-1])
        return jnp.concatenate(
            [_resample(spectral.area_matrix(cfg.scales[k + 1], cfg.latent_len), fh) for k, fh in enumerate(fhats)],
            axis=1,
        )


class SDAT(nn.Module):
    """The tokenizer. Parameters: patchwise_embed, encoder, quant_conv, quantizer, post_quant_conv,
    decoder, patchwise_proj (the last and first only when `cfg.patchwise`)."""

    cfg: SDATConfig
    dtype: Dtype = jnp.float32  # compute dtype of encoder/decoder convs (params stay fp32)
    # how convs / GroupNorms / attention compute (same params, same function); None: `default_impl()`, the
    # original paths on the CPU, `ACCELERATOR_IMPL` on accelerators
    impl: LayerImpl | None = None

    def setup(self):
        impl = self.impl or default_impl()
        cfg, ci = self.cfg, impl.conv
        if cfg.patchwise:
            self.patchwise_embed = PatchwiseEmbed(cfg)
            self.patchwise_proj = PatchwiseProj(cfg)
        self.encoder = Encoder(cfg, self.dtype, impl)
        self.decoder = Decoder(cfg, self.dtype, impl)
        self.quant_conv = Conv1d(cfg.code_dim, cfg.quant_conv_ks, gain=cfg.init_gain, impl=ci)
        self.post_quant_conv = Conv1d(cfg.code_dim, cfg.quant_conv_ks, gain=cfg.init_gain, impl=ci)
        self.quantizer = Quantizer(cfg, ci)

    # ---------------------------------------------------------------- pieces
    def check_actions(self, a):
        cfg = self.cfg
        if a.ndim != 3 or a.shape[1] != cfg.horizon or a.shape[2] != cfg.action_dim:
            raise ValueError(
                f"actions have shape {tuple(a.shape)}, this tokenizer expects (B, {cfg.horizon}, {cfg.action_dim})"
            )

    def embed(self, a, train: bool = False):
        self.check_actions(a)
        a = a.astype(jnp.float32)
        return self.patchwise_embed(a, train) if self.cfg.patchwise else a

    def latent(self, a, train: bool = False):
        """Actions (B, H, D) -> f (B, L, C), fp32 (the latent that is quantised)."""
        enc = self.encoder(self.embed(a, train), train)
        return self.quant_conv(enc.astype(jnp.float32))

    def decode_latent(self, fhat, train: bool = False):
        """f_hat (B, L, C) -> raw reconstruction (B, H, O) fp32."""
        z = self.decoder(self.post_quant_conv(fhat), train)
        return self.patchwise_proj(z, train) if self.cfg.patchwise else z.astype(jnp.float32)

    # ---------------------------------------------------------------- API
    def encode(self, a):
        """Actions (B, H, D) -> token indices [K x (B, n_k) int32]."""
        return self.quantizer(self.latent(a))["idx"]

    def decode_indices(self, idx_list):
        """Token indices -> raw reconstruction (B, H, O) from all K scales."""
        return self.decode_latent(self.quantizer.indices_to_fhat(idx_list)[-1])

    def partial_reconstructions(self, idx_list):
        """Token indices -> [K x (B, H, O)]: x_k decoded from f_hat_k (scales <= k)."""
        fh = self.quantizer.indices_to_fhat(idx_list)
        b = fh[0].shape[0]
        x = self.decode_latent(jnp.concatenate(fh, axis=0))
        return [x[k * b : (k + 1) * b] for k in range(len(fh))]

    def teacher_forcing_inputs(self, idx_list):
        """Token indices -> (B, n_2 + ... + n_K, C): what the policy feeds at scales 2..K."""
        return self.quantizer.next_scale_inputs(idx_list)

    def fhat_from_indices(self, idx_list):
        return self.quantizer.indices_to_fhat(idx_list)

    def accumulate(self, k: int, fhat, idx_k):
        """Autoregressive decoding, after scale k (0-based) is chosen: f_hat_k from f_hat_{k-1}."""
        return self.quantizer.accumulate(k, fhat, idx_k)

    def scale_input(self, k: int, fhat):
        """Autoregressive decoding: the next scale's input (B, n_{k+1}, C) from f_hat_k."""
        return self.quantizer.scale_input(k, fhat)

    def codebook_vectors(self, idx):
        """Codebook rows E[idx] (..., C)."""
        return self.quantizer.embedding[idx]

    def __call__(self, a, train: bool = False, partials: bool = True):
        """Training forward. Returns dict: xhat (B, H, O) straight-through final reconstruction,
        xhat_k [K] (partials, gradients reach codebook/phi), idx, f, fhat, rest_down, vq_loss.

        The final and partial decodes run as one batched decoder call."""
        f = self.latent(a, train)
        q = self.quantizer(f)
        b = a.shape[0]
        inputs = [q["st"]] + (q["partial_inputs"] if partials else [])
        x = self.decode_latent(jnp.concatenate(inputs, axis=0), train)
        out = {k: q[k] for k in ("idx", "fhat", "rest_down", "vq_loss")}
        out["f"] = f
        out["xhat"] = x[:b]
        out["xhat_k"] = [x[(k + 1) * b : (k + 2) * b] for k in range(len(inputs) - 1)]
        return out
