"""Attention masks of the next-scale policy: a bidirectional context prefix, then block-causal scales.

Letters: B batch, C context tokens, K scales, n_k tokens of scale k, T = C + sum(n_k) tokens,
S key length of a cached decode step. Masks are bool, True = the query (row) may attend the key
(column).

Sequence = [context ; scale-1 tokens ; ... ; scale-K tokens]. Every token has a level:
lvl(context) = 0, lvl(scale k) = k (1-based), and

    M[b, i, j] = lvl_i >= lvl_j  and  valid[b, j]

so the context is a bidirectional prefix that never sees action tokens, scale k sees the context
and scales <= k, and tokens of one scale see each other. Padded context keys are hidden from every
query; padded context *queries* keep their row (it is never read), as the released MINT-Light does.

The same mask in openpi's form (MINT-4B): `make_att_2d_masks(pad_masks, att_masks)` with
`att_masks = [0]*C + sum_k ([1] + [0]*(n_k - 1))`; the cumsum of `att_masks` is exactly the level,
so the two agree on valid rows (openpi additionally blanks padded query rows).

A cached decode step of scale k runs only the n_k query tokens of that scale against keys
[cached context ; cached scales < k ; scale k itself]: `decode_step_mask`.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from mint_jax.errors import ConfigError


def _check_scales(scales: Sequence[int]) -> tuple[int, ...]:
    scales = tuple(int(n) for n in scales)
    if not scales or any(n < 1 for n in scales):
        raise ConfigError(f"scales must be a non-empty list of positive token counts, got {scales}")
    return scales


def level_ids(num_context: int, scales: Sequence[int]) -> np.ndarray:
    """(T,) int32 levels: 0 for the `num_context` context tokens, k for the n_k tokens of scale k."""
    scales = _check_scales(scales)
    if num_context < 0:
        raise ConfigError(f"num_context must be >= 0, got {num_context}")
    parts = [np.zeros(num_context, np.int32)] + [np.full(n, k, np.int32) for k, n in enumerate(scales, 1)]
    return np.concatenate(parts)


def scale_slices(num_context: int, scales: Sequence[int]) -> list[slice]:
    """Token positions of each scale in the full sequence: `[slice(C, C + n_1), ...]`."""
    scales = _check_scales(scales)
    starts = num_context + np.concatenate([[0], np.cumsum(scales)[:-1]])
    return [slice(int(s), int(s) + n) for s, n in zip(starts, scales)]


def _full_valid(context_valid_BC, num_actions: int):
    context_valid_BC = jnp.asarray(context_valid_BC, bool)
    if context_valid_BC.ndim != 2:
        raise ConfigError(f"context_valid must be (B, C) bool, got shape {context_valid_BC.shape}")
    b = context_valid_BC.shape[0]
    return jnp.concatenate([context_valid_BC, jnp.ones((b, num_actions), bool)], axis=1)


def attention_mask(context_valid_BC, scales: Sequence[int]):
    """(B, T, T) bool hybrid mask of §5.7: `M[b, i, j] = lvl_i >= lvl_j and valid[b, j]`."""
    scales = _check_scales(scales)
    c = np.shape(context_valid_BC)[-1]
    lvl_T = jnp.asarray(level_ids(c, scales))
    valid_BT = _full_valid(context_valid_BC, sum(scales))
    causal_TT = lvl_T[:, None] >= lvl_T[None, :]
    return causal_TT[None] & valid_BT[:, None, :]


def att_masks(num_context: int, scales: Sequence[int]) -> np.ndarray:
    """(T,) int32 openpi `att_masks` pattern: `[0]*C + sum_k ([1] + [0]*(n_k - 1))`."""
    scales = _check_scales(scales)
    parts = [np.zeros(num_context, np.int32)]
    for n in scales:
        block = np.zeros(n, np.int32)
        block[0] = 1
        parts.append(block)
    return np.concatenate(parts)


def make_att_2d_masks(pad_masks_BT, att_masks_T):
    """openpi / big_vision prefix-LM mask from a pad mask and a block-start pattern.

    A token attends every valid token whose cumulative `att_masks` is <= its own; padded tokens
    neither attend nor are attended. `att_masks` is (T,) (shared) or (B, T).
    """
    pad_BT = jnp.asarray(pad_masks_BT, bool)
    if pad_BT.ndim != 2:
        raise ConfigError(f"pad_masks must be (B, T), got shape {pad_BT.shape}")
    ar = jnp.asarray(att_masks_T, jnp.int32)
    ar_BT = jnp.broadcast_to(ar, pad_BT.shape)
    cum_BT = jnp.cumsum(ar_BT, axis=1)
    causal_BTT = cum_BT[:, None, :] <= cum_BT[:, :, None]
    pad_BTT = pad_BT[:, None, :] & pad_BT[:, :, None]
    return causal_BTT & pad_BTT


def decode_step_mask(context_valid_BC, scales: Sequence[int], k: int):
    """Mask of a cached decode step of scale k (1-based): (B, n_k, S) bool.

    Keys are [context (C) ; scales < k ; scale k], S = C + n_1 + ... + n_k: the context padding,
    then all ones (§5.7 inference, "mask = [context valid ; ones(generated + n_k)]").
    Equal to rows `scale_slices(C, scales)[k-1]` of
    `attention_mask` (first S columns).
    """
    scales = _check_scales(scales)
    if not 1 <= k <= len(scales):
        raise ConfigError(f"decode scale k must be in 1..{len(scales)} (1-based), got {k}")
    ctx_BC = jnp.asarray(context_valid_BC, bool)
    b, c = ctx_BC.shape
    n_k, seen = scales[k - 1], sum(scales[:k])
    keys_BS = jnp.concatenate([ctx_BC, jnp.ones((b, seen), bool)], axis=1)
    return jnp.broadcast_to(keys_BS[:, None, :], (b, n_k, c + seen))
