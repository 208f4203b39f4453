"""SDAT losses: the released trainer's set, and spectral options that really are spectral.

Reference (`SDAT/trainer.py`, patchwise model), with x = straight-through final reconstruction and
x_k = partial reconstruction from scales <= k:

    L_vq   = (1/K) sum_k beta mse(sg f_hat_k, f) + mse(f_hat_k, sg f)          (from the quantizer)
    L_rec  = sum_groups w_g mean|x_g - a_g| + sum_grippers w_g CE(logits_g, [a_g > thr])
    L_l2   = mse(x_cont, a_cont)
    L_spec = (1/K) sum_k mse(D x_k,cont, D a_cont)                             (D: orthonormal DCT on time)
    L      = w_vq L_vq + w_l1 L_rec + w_l2 L_l2 + w_dct L_spec

Parseval: D is orthonormal, so `mse(D x, D a) == mse(x, a)` -- the reference's "DCT loss" is the
time-domain MSE of every partial reconstruction. The other `spectral_loss` options change that:

* 'l1'       mean |D x_k - D a|: an L1 on coefficients is *not* an L1 in time (sparsity in frequency).
* 'weighted' mean w_f (D x_k - D a)^2 with w_f = (1 + f)^gamma / mean(...): frequency-weighted.
* 'band'     scale k is asked to reconstruct only the lowest m_k frequencies: target M_k D a (higher
             coefficients of the target zeroed), so coarse scales are explicitly low-pass.
             Default m_k = H n_k / n_K (frequencies in proportion to tokens).

Grippers are excluded from every spectral/L2 term (they are binary: CE only).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax import spectral
from mint_jax.tokenizer.config import SDATConfig
from mint_jax.tokenizer.model import gripper_class


def band_sizes(cfg: SDATConfig) -> tuple[int, ...]:
    if cfg.band_sizes:
        return tuple(int(m) for m in cfg.band_sizes)
    return tuple(max(1, round(cfg.horizon * n / cfg.scales[-1])) for n in cfg.scales)


def _target_dims(cfg: SDATConfig) -> np.ndarray:
    """Action dims matching the raw output channels `cfg.spectral_dims`."""
    if cfg.patchwise:
        return np.asarray(cfg.layout.continuous_dims)[np.asarray(cfg.spectral_dims)]
    return np.asarray(cfg.spectral_dims)


def spectral_term(cfg: SDATConfig, x_k, a, k: int):
    """One partial reconstruction's spectral loss (B, H, O) vs actions (B, H, D)."""
    chans = np.asarray(cfg.spectral_dims)
    d = jnp.asarray(spectral.dct_matrix(cfg.horizon))
    hi = jax.lax.Precision.HIGHEST
    fx = jnp.einsum("ft,btc->bfc", d, x_k[..., chans].astype(jnp.float32), precision=hi)
    fa = jnp.einsum("ft,btc->bfc", d, a[..., _target_dims(cfg)].astype(jnp.float32), precision=hi)
    kind = cfg.spectral_loss
    if kind == "mse":
        return jnp.mean(jnp.square(fx - fa))
    if kind == "l1":
        return jnp.mean(jnp.abs(fx - fa))
    if kind == "weighted":
        w = (1.0 + np.arange(cfg.horizon)) ** cfg.spectral_gamma
        w = jnp.asarray(w / w.mean(), jnp.float32)[None, :, None]
        return jnp.mean(w * jnp.square(fx - fa))
    if kind == "band":
        m = jnp.asarray(spectral.lowpass_mask(cfg.horizon, band_sizes(cfg)[k]), jnp.float32)[None, :, None]
        return jnp.mean(jnp.square(fx - m * fa))
    raise ValueError(f"unknown spectral_loss {kind!r}")


def cross_entropy(logits, labels):
    """Mean over all positions of -log_softmax(logits)[label] (torch F.cross_entropy)."""
    logp = jax.nn.log_softmax(logits.astype(jnp.float32), axis=-1)
    return -jnp.mean(jnp.take_along_axis(logp, labels[..., None], axis=-1))


def reconstruction_terms(cfg: SDATConfig, x, a) -> dict:
    """Per-branch L1 (continuous groups) and CE (grippers) of the final reconstruction."""
    terms, lay = {}, cfg.layout
    if not cfg.patchwise:
        return {"l1": jnp.mean(jnp.abs(x - a))}
    off = 0
    for name, dims in lay.groups:
        terms[f"l1_{name}"] = jnp.mean(jnp.abs(x[..., off : off + len(dims)] - a[..., np.asarray(dims)]))
        off += len(dims)
    cls = gripper_class(a, cfg)
    for i in range(len(lay.grippers)):
        name = "ce_grip" if len(lay.grippers) == 1 else f"ce_grip{i}"
        terms[name] = cross_entropy(x[..., off + 2 * i : off + 2 * i + 2], cls[..., i])
    return terms


def sdat_loss(cfg: SDATConfig, out: dict, a) -> tuple[jax.Array, dict]:
    """Total loss and every term (floats) from `SDAT.__call__` output `out` and actions `a`."""
    a = a.astype(jnp.float32)
    x = out["xhat"]
    rec = reconstruction_terms(cfg, x, a)
    w = cfg.branch_weights or (1.0,) * len(rec)
    l_rec = sum(wi * v for wi, v in zip(w, rec.values()))
    if cfg.patchwise:
        n = len(cfg.layout.continuous_dims)
        x_cont, a_cont = x[..., :n], a[..., np.asarray(cfg.layout.continuous_dims)]
    else:
        x_cont, a_cont = x, a
    l_l2 = jnp.mean(jnp.square(x_cont - a_cont))
    spec = [spectral_term(cfg, xk, a, k) for k, xk in enumerate(out["xhat_k"])]
    l_spec = sum(spec) / len(spec) if spec else jnp.zeros(())
    total = cfg.w_vq * out["vq_loss"] + cfg.w_l1 * l_rec + cfg.w_l2 * l_l2 + cfg.w_dct * l_spec
    terms = {
        "vq": out["vq_loss"],
        "rec": l_rec,
        "l2": l_l2,
        "spectral": l_spec,
        "total": total,
        "l1_cont": jnp.mean(jnp.abs(x_cont - a_cont)),
        **rec,
    }
    for k, v in enumerate(spec):
        terms[f"spectral_s{k + 1}"] = v
    return total, terms
