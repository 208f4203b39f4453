"""Constant matrices for time-axis transforms: orthonormal DCT, frequency bands, resampling.

Everything here is a small numpy matrix built once (in float64, returned as float32 unless asked),
so transforms are plain matmuls/einsums that XLA fuses and that behave identically on CPU, GPU and
TPU. Time is the axis the matrix contracts with (`apply_time`).

* `dct_matrix(n)`: orthonormal DCT-II, `D[k, t] = sqrt(2/n) s_k cos(pi/n (t + 1/2) k)`, `s_0 = 1/sqrt 2`.
  Equal to `scipy.fft.dct(np.eye(n), axis=0, norm="ortho")`; its inverse (DCT-III) is `D.T`.
  Orthonormal => Parseval: `||D x||^2 == ||x||^2`, so an MSE on DCT coefficients *equals* the
  time-domain MSE. Spectral losses that differ from time-domain ones must weight or select
  frequencies (see `tokenizer/losses.py`).
* `band_masks(n, edges)`: boolean masks over DCT frequencies, one per band.
* `area_matrix(n_out, n_in)`: torch `F.interpolate(mode="area")` = adaptive average pooling, bins
  `[floor(i n_in / n_out), ceil((i+1) n_in / n_out))`. `jax.image.resize` is not equivalent.
* `linear_matrix(n_out, n_in)`: torch `F.interpolate(mode="linear", align_corners=False)`:
  `src = (i + 1/2) n_in / n_out - 1/2`, clamped at 0, linear between floor(src) and the next sample.
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np


@functools.cache
def _dct64(n: int) -> np.ndarray:
    t = np.arange(n)[None, :]
    k = np.arange(n)[:, None]
    d = np.sqrt(2.0 / n) * np.cos(np.pi / n * (t + 0.5) * k)
    d[0] /= np.sqrt(2.0)
    return d


def dct_matrix(n: int, dtype=np.float32) -> np.ndarray:
    """(n, n) orthonormal DCT-II matrix: coefficients = D @ x (x along time)."""
    if n < 1:
        raise ValueError(f"DCT size must be >= 1, got {n}")
    return _dct64(n).astype(dtype)


def idct_matrix(n: int, dtype=np.float32) -> np.ndarray:
    """(n, n) orthonormal DCT-III (inverse of `dct_matrix`): x = D.T @ coefficients."""
    return _dct64(n).T.astype(dtype)


def band_masks(n: int, edges) -> np.ndarray:
    """(num_bands, n) boolean masks of DCT frequencies: band b = [edges[b], edges[b+1]).

    `edges` must start at 0, increase strictly and end at n, e.g. (0, 1, 2, 4, 8, 16) for n = 16.
    """
    edges = [int(e) for e in edges]
    if edges[0] != 0 or edges[-1] != n or any(b <= a for a, b in zip(edges, edges[1:])):
        raise ValueError(f"band edges {edges} must increase strictly from 0 to {n}")
    f = np.arange(n)
    return np.stack([(f >= a) & (f < b) for a, b in zip(edges, edges[1:])])


def octave_edges(n: int) -> tuple[int, ...]:
    """Default band edges: 0, 1, 2, 4, 8, ... up to n (DC, then octaves)."""
    edges, e = [0, 1], 2
    while e < n:
        edges.append(e)
        e *= 2
    return tuple(edges + [n]) if n > 1 else (0, 1)


def lowpass_mask(n: int, m: int) -> np.ndarray:
    """(n,) boolean mask of the lowest m DCT frequencies."""
    if not 0 <= m <= n:
        raise ValueError(f"low-pass size {m} not in [0, {n}]")
    return np.arange(n) < m


@functools.cache
def _area64(n_out: int, n_in: int) -> np.ndarray:
    m = np.zeros((n_out, n_in))
    for i in range(n_out):
        start = (i * n_in) // n_out
        end = -((-(i + 1) * n_in) // n_out)  # ceil
        m[i, start:end] = 1.0 / (end - start)
    return m


def area_matrix(n_out: int, n_in: int, dtype=np.float32) -> np.ndarray:
    """(n_out, n_in) torch-`area` resampling (adaptive average pooling)."""
    if n_out < 1 or n_in < 1:
        raise ValueError(f"resampling sizes must be >= 1, got {n_out} <- {n_in}")
    return _area64(n_out, n_in).astype(dtype)


@functools.cache
def _linear64(n_out: int, n_in: int) -> np.ndarray:
    m = np.zeros((n_out, n_in))
    scale = n_in / n_out
    for i in range(n_out):
        src = max((i + 0.5) * scale - 0.5, 0.0)
        i0 = min(int(np.floor(src)), n_in - 1)
        i1 = min(i0 + 1, n_in - 1)
        w1 = src - i0
        m[i, i0] += 1.0 - w1
        m[i, i1] += w1
    return m


def linear_matrix(n_out: int, n_in: int, dtype=np.float32) -> np.ndarray:
    """(n_out, n_in) torch-`linear` resampling with align_corners=False."""
    if n_out < 1 or n_in < 1:
        raise ValueError(f"resampling sizes must be >= 1, got {n_out} <- {n_in}")
    return _linear64(n_out, n_in).astype(dtype)


def apply_time(matrix, x, axis: int = -2):
    """Contract `matrix` (n_out, n_in) with the time axis of `x` (default: (..., T, C) layout).

    Works for numpy and jax arrays (uses `x`'s array namespace via `einsum` on `moveaxis`)."""

    xp = np if isinstance(x, np.ndarray) else jnp
    x = xp.moveaxis(x, axis, -1)
    y = xp.einsum("...t,ot->...o", x, xp.asarray(matrix, dtype=x.dtype))
    return xp.moveaxis(y, -1, axis)
