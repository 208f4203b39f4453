"""SDAT tokenizer diagnostics: codebook use, per-scale reconstruction error, spectral disentanglement.

All metrics are per scale k = 1..K, computed from the token indices `idx_k` (B, n_k) and the partial
reconstructions x̂_k (decoded from f̂_k = the sum of scales <= k; raw decoder output (B, H, O) as
`SDAT.partial_reconstructions` returns it). Sums are accumulated in float64 over the whole data set,
so `evaluate` (batched) gives the same numbers as the pure functions on everything at once.

Codebook (`codebook_stats`), with c_k[v] = how often code v is chosen at scale k (over all chunks
and the n_k positions) and p_k = c_k / sum(c_k):

    usage_k          = #{v : c_k[v] > 0} / V                (fraction of the V codes used at scale k)
    perplexity_k     = exp(-sum_v p_k[v] ln p_k[v])         (0 ln 0 = 0; 1 = one code, V = uniform)
    top_code_share_k = max_v p_k[v]                         (share of the most-used code)

`usage_all` / `perplexity_all` / `top_code_share_all` are the same for the histogram pooled over
all scales (the codebook is shared by the scales).

Reconstruction (`scale_errors`), continuous dims only (grippers are binary):

    mse_k = mean (x̂_k - a)^2,   l1_k = mean |x̂_k - a|     over chunks, steps and continuous dims
    mse_per_group / l1_per_group: the same restricted to each continuous group of the layout
    explained_per_dim[name][k] = 1 - sum (x̂_k - a)^2 / sum (a - mean a)^2   per continuous dim (None
                     for a constant dim): the share of that dim's variance scale <= k recovers, so a dim
                     the tokenizer ignores shows as ≈ 0 even when the pooled MSE looks small
    gripper_acc_k = mean [argmax(logits_k) == (a_grip > threshold)]   over chunks, steps, grippers

(`gripper_acc` entries are None when the layout has no grippers.) Continuous dims are the raw
output's first len(continuous_dims) channels against `a[..., layout.continuous_dims]` (branch
order); a non-patchwise model outputs every action dim in order, so all of them are compared.

Spectral disentanglement (`band_energy`). D is the orthonormal DCT-II along time (`spectral`),
applied to the channels of the spectral loss (`cfg.spectral_dims`: the continuous dims unless
`dct_channels` says otherwise), P_b selects the DCT frequencies of band b = [e_b, e_{b+1}) (default
edges `spectral.octave_edges(H)`: DC, 1, 2-3, 4-7, ...), and ||.||^2 sums over chunks, frequencies
in the band and channels:

    target_share[b]      = ||P_b D a||^2 / ||D a||^2                  (where the data's energy is)
    explained[k, b]      = 1 - ||P_b D (a - x̂_k)||^2 / ||P_b D a||^2   (share of band b recovered by scales <= k)
    explained_increment[k, b] = explained[k, b] - explained[k-1, b],  explained[0, b] = 0
                                                                      (the share scale k adds)
    contribution_share[k, b]  = ||P_b D (x̂_k - x̂_{k-1})||^2 / sum_j ||P_b D (x̂_j - x̂_{j-1})||^2,  x̂_0 = 0
                                (energy of scale k's own contribution in band b, normalised per band:
                                 each band's column sums to 1 over the scales)
    contribution_vs_target[k, b] = ||P_b D (x̂_k - x̂_{k-1})||^2 / ||P_b D a||^2
    contribution_centroid[k] = sum_f f ||D_f (x̂_k - x̂_{k-1})||^2 / sum_f ||D_f (x̂_k - x̂_{k-1})||^2
                                (mean DCT frequency index of scale k's contribution)
    explained_all[k]     = 1 - ||D (a - x̂_k)||^2 / ||D a||^2   (all frequencies; = time domain, Parseval)

A disentangled tokenizer has explained_increment concentrated on low bands for k = 1 and moving to
higher bands with k, and an increasing contribution_centroid. Ratios with a zero denominator (a band
the data has no energy in) are None. `explained` can be negative (x̂_k worse than predicting 0).

Pictures: `plot_reconstructions` (ground truth vs x̂_1..x̂_K per continuous dim for a few chunks)
and `plot_band_energy` (heatmap of explained increments, stacked bars of the per-band contribution
shares). Both write a PNG atomically (temporary file in the same folder, then rename) and return
the path; they use matplotlib's Agg canvas directly (no pyplot state).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax import spectral
from mint_jax.files import figure, save_figure
from mint_jax.tokenizer.api import Tokenizer
from mint_jax.tokenizer.config import SDATConfig
from mint_jax.tokenizer.model import SDAT


# ---------------------------------------------------------------------------- helpers
def _np(x) -> np.ndarray:
    return np.asarray(jax.device_get(x))


def _json(x):
    """numpy scalars/arrays -> Python floats / nested lists; NaN -> None."""
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 0:
        v = float(a)
        return None if math.isnan(v) else v
    return [_json(v) for v in a]


def _ratio(num, den) -> np.ndarray:
    """num / den elementwise, NaN where den == 0."""
    num, den = np.broadcast_arrays(np.asarray(num, np.float64), np.asarray(den, np.float64))
    out = np.full(num.shape, np.nan)
    ok = den != 0
    out[ok] = num[ok] / den[ok]
    return out


def _continuous_channels(cfg: SDATConfig) -> tuple[np.ndarray, np.ndarray]:
    """(raw output channels, matching action dims) of the continuous part."""
    if cfg.patchwise:
        dims = np.asarray(cfg.layout.continuous_dims)
        return np.arange(len(dims)), dims
    d = np.arange(cfg.action_dim)
    return d, d


def _spectral_channels(cfg: SDATConfig) -> tuple[np.ndarray, np.ndarray]:
    """(raw output channels, matching action dims) that enter the spectral loss."""
    chans = np.asarray(cfg.spectral_dims)
    dims = np.asarray(cfg.layout.continuous_dims)[chans] if cfg.patchwise else chans
    return chans, dims


def dim_names(cfg: SDATConfig) -> dict[int, str]:
    """Action dim -> readable name from the layout ('pos[0]', ..., 'grip')."""
    names = {d: f"{n}[{j}]" for n, g in cfg.layout.groups for j, d in enumerate(g)}
    g = cfg.layout.grippers
    names.update({d: "grip" if len(g) == 1 else f"grip{i}" for i, d in enumerate(g)})
    return names


def _check_partials(cfg: SDATConfig, partials_raw, actions) -> tuple[list[np.ndarray], np.ndarray]:
    a = np.asarray(actions, np.float64)
    parts = [np.asarray(_np(x), np.float64) for x in partials_raw]
    out_dim = cfg.layout.output_dim if cfg.patchwise else cfg.action_dim
    if a.ndim != 3 or a.shape[1:] != (cfg.horizon, cfg.action_dim):
        raise ValueError(f"actions have shape {a.shape}, expected (B, {cfg.horizon}, {cfg.action_dim})")
    if len(parts) != cfg.num_scales:
        raise ValueError(f"{len(parts)} partial reconstructions given, the tokenizer has {cfg.num_scales} scales")
    for k, x in enumerate(parts):
        if x.shape != (a.shape[0], cfg.horizon, out_dim):
            raise ValueError(
                f"partial reconstruction x_{k + 1} has shape {x.shape}, expected the raw "
                f"decoder output ({a.shape[0]}, {cfg.horizon}, {out_dim})"
            )
    return parts, a


# ---------------------------------------------------------------------------- codebook
def _codebook_sums(idx_list, V: int) -> np.ndarray:
    counts = []
    for k, idx in enumerate(idx_list):
        i = np.asarray(_np(idx)).reshape(-1)
        if i.size and (i.min() < 0 or i.max() >= V):
            raise ValueError(f"scale {k + 1} has indices outside [0, {V})")
        counts.append(np.bincount(i.astype(np.int64), minlength=V))
    return np.stack(counts).astype(np.int64)


def _perplexity(c: np.ndarray) -> float:
    n = c.sum()
    if n == 0:
        return float("nan")
    p = c[c > 0] / n
    return float(np.exp(-np.sum(p * np.log(p))))


def _codebook_finalize(counts: np.ndarray) -> dict:
    V = counts.shape[1]
    pooled = counts.sum(0)
    return {
        "codebook_size": int(V),
        "used_codes": [int((c > 0).sum()) for c in counts],
        "usage": _json([(c > 0).sum() / V for c in counts]),
        "perplexity": _json([_perplexity(c) for c in counts]),
        "top_code_share": _json([_ratio(c.max(), c.sum()) for c in counts]),
        "used_codes_all": int((pooled > 0).sum()),
        "usage_all": float((pooled > 0).sum() / V),
        "perplexity_all": _json(_perplexity(pooled)),
        "top_code_share_all": _json(_ratio(pooled.max(), pooled.sum())),
    }


def codebook_stats(idx_list, V: int) -> dict:
    """Per-scale and pooled codebook usage and perplexity of token indices [K x (B, n_k)]."""
    return _codebook_finalize(_codebook_sums(idx_list, V))


# ---------------------------------------------------------------------------- errors
def _error_sums(cfg: SDATConfig, parts: list[np.ndarray], a: np.ndarray) -> dict:
    raw_c, dims_c = _continuous_channels(cfg)
    pos = {int(d): j for j, d in enumerate(dims_c)}
    groups = [np.asarray([pos[d] for d in g]) for _, g in cfg.layout.groups]
    tgt = a[..., dims_c]
    K, G = len(parts), len(groups)
    s = {
        "sq": np.zeros(K),
        "abs": np.zeros(K),
        "n": float(tgt.size),
        "g_sq": np.zeros((K, G)),
        "g_abs": np.zeros((K, G)),
        "g_n": np.asarray([float(tgt[..., g].size) for g in groups]),
        "grip_ok": np.zeros(K),
        "grip_n": 0.0,
        "d_sq": np.zeros((K, len(dims_c))),
        "d_sum": tgt.sum(axis=(0, 1)),
        "d_sum2": (tgt * tgt).sum(axis=(0, 1)),
        "d_n": float(tgt.shape[0] * tgt.shape[1]),
    }
    grips = cfg.layout.grippers if cfg.patchwise else ()
    labels = [(a[..., d] > cfg.layout.gripper_threshold) for d in grips]
    s["grip_n"] = float(sum(lab.size for lab in labels))
    n = len(raw_c)
    for k, x in enumerate(parts):
        e = x[..., raw_c] - tgt
        s["sq"][k], s["abs"][k] = np.sum(e * e), np.sum(np.abs(e))
        s["d_sq"][k] = np.sum(e * e, axis=(0, 1))
        for gi, g in enumerate(groups):
            s["g_sq"][k, gi], s["g_abs"][k, gi] = np.sum(e[..., g] ** 2), np.sum(np.abs(e[..., g]))
        for i, lab in enumerate(labels):
            pred = np.argmax(x[..., n + 2 * i : n + 2 * i + 2], axis=-1) == 1
            s["grip_ok"][k] += np.sum(pred == lab)
    return s


def _add_sums(acc: dict | None, s: dict) -> dict:
    if acc is None:
        return {k: np.array(v, dtype=np.float64, copy=True) for k, v in s.items()}
    return {k: acc[k] + s[k] for k in acc}


def _error_finalize(cfg: SDATConfig, s: dict) -> dict:
    names = [n for n, _ in cfg.layout.groups]
    K = len(s["sq"])
    acc = _ratio(s["grip_ok"], s["grip_n"]) if s["grip_n"] else np.full(K, np.nan)
    return {
        "mse": _json(_ratio(s["sq"], s["n"])),
        "l1": _json(_ratio(s["abs"], s["n"])),
        "mse_per_group": {nm: _json(_ratio(s["g_sq"][:, i], s["g_n"][i])) for i, nm in enumerate(names)},
        "l1_per_group": {nm: _json(_ratio(s["g_abs"][:, i], s["g_n"][i])) for i, nm in enumerate(names)},
        "gripper_acc": _json(acc),
        "explained_per_dim": _explained_per_dim(cfg, s),
    }


def _explained_per_dim(cfg: SDATConfig, s: dict) -> dict:
    names = dim_names(cfg)
    _, dims_c = _continuous_channels(cfg)
    dev = s["d_sum2"] - s["d_sum"] ** 2 / max(s["d_n"], 1.0)  # sum (a - mean a)^2 per dim
    out = {}
    for j, d in enumerate(dims_c):
        const = dev[j] <= 1e-12 * max(s["d_n"], 1.0)
        out[names.get(int(d), f"dim{int(d)}")] = (
            None if const else [float(1.0 - s["d_sq"][k, j] / dev[j]) for k in range(len(s["sq"]))]
        )
    return out


def scale_errors(cfg: SDATConfig, partials_raw, actions) -> dict:
    """MSE / L1 of each partial reconstruction on the continuous dims, and its gripper accuracy.

    `partials_raw`: K raw decoder outputs (B, H, O); `actions`: (B, H, D) targets."""
    parts, a = _check_partials(cfg, partials_raw, actions)
    return _error_finalize(cfg, _error_sums(cfg, parts, a))


# ---------------------------------------------------------------------------- spectra
def _band_sums(cfg: SDATConfig, parts: list[np.ndarray], a: np.ndarray) -> dict:
    chans, dims = _spectral_channels(cfg)
    D = spectral.dct_matrix(cfg.horizon, np.float64)
    fa = np.einsum("ft,btc->bfc", D, a[..., dims])
    K, H = len(parts), cfg.horizon
    s = {"target": np.sum(fa * fa, axis=(0, 2)), "resid": np.zeros((K, H)), "contrib": np.zeros((K, H))}
    prev = np.zeros_like(fa)
    for k, x in enumerate(parts):
        fx = np.einsum("ft,btc->bfc", D, x[..., chans])
        s["resid"][k] = np.sum((fa - fx) ** 2, axis=(0, 2))
        s["contrib"][k] = np.sum((fx - prev) ** 2, axis=(0, 2))
        prev = fx
    return s


def _band_finalize(cfg: SDATConfig, s: dict, edges) -> dict:
    edges = tuple(int(e) for e in (edges if edges is not None else spectral.octave_edges(cfg.horizon)))
    M = spectral.band_masks(cfg.horizon, edges).astype(np.float64)  # (nb, H)
    E = M @ s["target"]  # (nb,)
    R = s["resid"] @ M.T  # (K, nb)
    C = s["contrib"] @ M.T  # (K, nb)
    explained = 1.0 - _ratio(R, E[None])
    inc = np.diff(np.concatenate([np.zeros((1, len(E))), explained]), axis=0)
    f = np.arange(cfg.horizon, dtype=np.float64)
    _, dims = _spectral_channels(cfg)
    names = dim_names(cfg)
    return {
        "band_edges": list(edges),
        "band_labels": [f"[{a},{b})" if b - a > 1 else f"{a}" for a, b in zip(edges, edges[1:])],
        "channels": [names[int(d)] for d in dims],
        "target_share": _json(_ratio(E, E.sum())),
        "explained": _json(explained),
        "explained_increment": _json(inc),
        "contribution_share": _json(_ratio(C, C.sum(0, keepdims=True))),
        "contribution_vs_target": _json(_ratio(C, E[None])),
        "contribution_centroid": _json(_ratio(s["contrib"] @ f, s["contrib"].sum(1))),
        "explained_all": _json(1.0 - _ratio(s["resid"].sum(1), s["target"].sum())),
    }


def band_energy(cfg: SDATConfig, partials_raw, actions, edges=None) -> dict:
    """Per-band explained energy, increments and contribution shares of the partial reconstructions
    (definitions in the module docstring). `edges`: DCT band edges, default octaves."""
    parts, a = _check_partials(cfg, partials_raw, actions)
    return _band_finalize(cfg, _band_sums(cfg, parts, a), edges)


# ---------------------------------------------------------------------------- evaluate
@functools.lru_cache(maxsize=16)
def encode_partials_fn(cfg: SDATConfig, dtype=jnp.float32):
    """Jitted (params, actions) -> (idx [K x (B, n_k)], partials [K x (B, H, O)])."""
    model = SDAT(cfg, dtype=dtype)

    def fwd(params, a):
        idx = model.apply({"params": params}, a, method=SDAT.encode)
        return idx, model.apply({"params": params}, idx, method=SDAT.partial_reconstructions)

    return jax.jit(fwd)


def evaluate(params, cfg: SDATConfig, actions, *, batch_size: int = 4096, edges=None) -> dict:
    """All metrics of the tokenizer `params` on `actions` (N, H, D), run in jitted batches.

    Returns a JSON-serialisable dict: num_chunks, scales, and sections `codebook`
    (`codebook_stats`), `reconstruction` (`scale_errors`), `spectral` (`band_energy`); per-scale
    entries are lists of K values (K x bands for the band tables)."""

    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    a = Tokenizer(params, cfg).check_actions(actions)
    n = a.shape[0]
    if n == 0:
        raise ValueError("evaluate needs at least one action chunk")
    bs = min(batch_size, n)
    fwd = encode_partials_fn(cfg)
    counts, err, band = None, None, None
    for start in range(0, n, bs):
        chunk = a[start : start + bs]
        m = chunk.shape[0]
        if m < bs:  # pad to the compiled batch shape, drop the padding from the outputs
            chunk = np.concatenate([chunk, np.repeat(chunk[-1:], bs - m, axis=0)])
        idx, parts = jax.device_get(fwd(params, jnp.asarray(chunk)))
        idx = [np.asarray(i)[:m] for i in idx]
        parts = [np.asarray(x, np.float64)[:m] for x in parts]
        tgt = a[start : start + m].astype(np.float64)
        c = _codebook_sums(idx, cfg.codebook_size)
        counts = c if counts is None else counts + c
        err = _add_sums(err, _error_sums(cfg, parts, tgt))
        band = _add_sums(band, _band_sums(cfg, parts, tgt))
    return {
        "num_chunks": int(n),
        "scales": [int(s) for s in cfg.scales],
        "codebook": _codebook_finalize(counts),
        "reconstruction": _error_finalize(cfg, err),
        "spectral": _band_finalize(cfg, band, edges),
    }


# ---------------------------------------------------------------------------- pictures
def plot_reconstructions(path, cfg: SDATConfig, actions, partials, n: int = 4, *, indices=None) -> str:
    """Ground truth vs x̂_1..x̂_K over time, one row per sample chunk, one column per continuous dim.

    `partials`: K raw decoder outputs (B, H, O) as `SDAT.partial_reconstructions` returns them;
    `indices`: which chunks (default: n spread evenly over the batch)."""
    parts, a = _check_partials(cfg, partials, actions)
    B = a.shape[0]
    if indices is None:
        indices = np.unique(np.linspace(0, B - 1, min(n, B)).round().astype(int))
    indices = [int(i) for i in indices]
    raw_c, dims_c, constant = plotted_dims(cfg, a)
    names = dim_names(cfg)
    K, C, rows = len(parts), len(raw_c), len(indices)
    fig = figure(max(4.0, 2.3 * C), 1.9 * rows + 0.8)
    axes = fig.subplots(rows, C, squeeze=False, sharex=True)
    t = np.arange(cfg.horizon)
    import matplotlib

    cmap = matplotlib.colormaps["plasma"]
    colors = [cmap(0.15 + 0.7 * k / max(K - 1, 1)) for k in range(K)]
    for r, b in enumerate(indices):
        for j in range(C):
            ax = axes[r, j]
            ax.plot(t, a[b, :, dims_c[j]], color="black", lw=2.0, label="ground truth")
            for k in range(K):
                ax.plot(
                    t,
                    parts[k][b, :, raw_c[j]],
                    color=colors[k],
                    lw=1.1,
                    ls="--" if k < K - 1 else "-",
                    label=f"x̂_{k + 1} (scales ≤ {k + 1})",
                )
            ax.tick_params(labelsize=7)
            ax.ticklabel_format(axis="y", useOffset=False)
            if r == 0:
                ax.set_title(names[int(dims_c[j])], fontsize=9)
            if j == 0:
                ax.set_ylabel(f"chunk {b}", fontsize=8)
            if r == rows - 1:
                ax.set_xlabel("step", fontsize=8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=K + 1, fontsize=8, frameon=False)
    if constant:
        fig.text(0.5, 0.005, f"not shown, constant in these chunks: {', '.join(constant)}", ha="center", fontsize=7)
    fig.tight_layout(rect=(0, 0.02 if constant else 0, 1, 1 - 0.45 / (1.9 * rows + 0.8)))
    return str(save_figure(fig, path, dpi=100))


def plotted_dims(cfg: SDATConfig, actions):
    """The continuous dims a reconstruction figure shows: (decoder channels, action dims, names of the dims
    left out because they are constant in `actions` (B, H, A); their error would be plotted as noise)."""
    raw_c, dims_c = _continuous_channels(cfg)
    names = dim_names(cfg)
    varies = [j for j in range(len(raw_c)) if not _constant(np.asarray(actions)[:, :, dims_c[j]])]
    if not varies:  # all constant: show them all rather than an empty figure
        return list(raw_c), list(dims_c), []
    constant = [names[int(dims_c[j])] for j in range(len(raw_c)) if j not in varies]
    return [raw_c[j] for j in varies], [dims_c[j] for j in varies], constant


def _constant(x) -> bool:
    """Whether values `x` are constant up to float noise (relative 1e-6)."""
    x = np.asarray(x, np.float64)
    return bool(np.ptp(x) <= 1e-6 * max(1.0, float(np.abs(x).max())))


def plot_band_energy(path, metrics: dict) -> str:
    """Heatmap of explained-energy increments (scale x DCT band) and stacked bars of each band's
    contribution energy split over the scales. `metrics`: `evaluate` output or `band_energy` output."""
    sp = metrics.get("spectral", metrics)
    inc = np.asarray(sp["explained_increment"], dtype=np.float64)
    share = np.asarray(sp["contribution_share"], dtype=np.float64)
    tshare = np.asarray(sp["target_share"], dtype=np.float64)
    labels = list(sp["band_labels"])
    K, nb = inc.shape
    fig = figure(max(8.0, 1.1 * nb * 2 + 2), 3.8)
    ax1, ax2 = fig.subplots(1, 2)
    lim = max(1.0, float(np.nanmax(np.abs(inc))) if np.isfinite(inc).any() else 1.0)
    im = ax1.imshow(np.nan_to_num(inc), cmap="RdBu_r", vmin=-lim, vmax=lim, aspect="auto")
    for k in range(K):
        for b in range(nb):
            txt = "n/a" if not np.isfinite(inc[k, b]) else f"{inc[k, b]:.2f}"
            ax1.text(
                b,
                k,
                txt,
                ha="center",
                va="center",
                fontsize=8,
                color="white" if np.isfinite(inc[k, b]) and abs(inc[k, b]) > 0.6 * lim else "black",
            )
    ax1.set_xticks(range(nb), labels, fontsize=8)
    ax1.set_yticks(range(K), [f"s{k + 1}" for k in range(K)], fontsize=8)
    ax1.set_xlabel("DCT band (frequency index)", fontsize=9)
    ax1.set_title("band energy explained, added by scale k", fontsize=10)
    fig.colorbar(im, ax=ax1, fraction=0.046, pad=0.04)

    import matplotlib

    cmap = matplotlib.colormaps["plasma"]
    bottom = np.zeros(nb)
    x = np.arange(nb)
    for k in range(K):
        h = np.nan_to_num(share[k])
        ax2.bar(x, h, bottom=bottom, color=cmap(0.15 + 0.7 * k / max(K - 1, 1)), label=f"s{k + 1}")
        bottom += h
    ticks = [f"{lab}\n{100 * s:.0f}%" if np.isfinite(s) else f"{lab}\nn/a" for lab, s in zip(labels, tshare)]
    ax2.set_xticks(x, ticks, fontsize=8)
    ax2.set_ylim(0, 1.05)
    ax2.set_xlabel("DCT band (share of target energy)", fontsize=9)
    ax2.set_title("each scale's contribution energy per band", fontsize=10)
    ax2.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), title="scale", title_fontsize=8)
    fig.tight_layout()
    return str(save_figure(fig, path, dpi=100))
