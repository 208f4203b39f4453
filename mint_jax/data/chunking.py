"""Action chunking: from each step t, the next H actions and a pad mask.

    chunk[t, i] = a[t + i]            for t + i < T          action_is_pad[t, i] = False
    chunk[t, i] = pad(a, mode)        for t + i >= T         action_is_pad[t, i] = True

Past the episode end (`pad_mode`):
    'hold'   motion deltas 0, gripper dims keep the episode's last gripper command ("stay put");
    'repeat' the episode's last action, all dims;
    'zero'   zeros, all dims.
"Zero" means zero in canonical units. Normalisation is elementwise, so normalising [T, D] first and
chunking after (with `zero` = the normalised image of 0) gives the same chunks at 1/H of the cost;
the pipeline does that.
"""

from __future__ import annotations

import numpy as np

from mint_jax.data._tf import tf


def chunk_actions(actions, horizon: int, pad_mode: str = "hold", gripper_dims=(6,), zero=None):
    """actions [T, D] -> (chunks [T, H, D], action_is_pad [T, H]) as tf tensors.

    `zero` [D]: what a zero action is in the units of `actions` (default 0; for normalised actions,
    the normalised zero)."""
    t = tf.shape(actions)[0]
    d = actions.shape[-1]
    idx = tf.range(t)[:, None] + tf.range(horizon)[None, :]  # [T, H]
    is_pad = idx >= t
    chunks = tf.gather(actions, tf.minimum(idx, t - 1))  # past the end: the last action
    if pad_mode == "repeat":
        return chunks, is_pad
    if pad_mode == "zero":
        keep = tf.zeros([d], tf.bool)
    elif pad_mode == "hold":
        keep = tf.constant(np.isin(np.arange(d), gripper_dims))
    else:
        raise ValueError(f"unknown pad_mode '{pad_mode}'")
    pad_value_keep = is_pad[..., None] & ~keep  # [T, H, D]: padded entries that are zeroed
    fill = tf.zeros_like(chunks) if zero is None else tf.broadcast_to(tf.cast(zero, chunks.dtype), tf.shape(chunks))
    return tf.where(pad_value_keep, fill, chunks), is_pad
