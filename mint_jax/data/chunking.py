"""Action chunking: from each step t, the next H actions and a pad mask.

    chunk[t, i] = a[t + i]            for t + i < T          action_is_pad[t, i] = False
    chunk[t, i] = pad(a, mode)        for t + i >= T         action_is_pad[t, i] = True

Past the episode end (`pad_mode`):
    'hold'   motion deltas 0, gripper dims keep the episode's last gripper command ("stay put");
    'repeat' the episode's last action, all dims;
    'zero'   zeros, all dims.
Chunking runs on canonical, unnormalised actions, so 'hold' pads with a true zero motion; normalising
afterwards is elementwise and maps it like any other value.
"""

from __future__ import annotations

import numpy as np

from mint_jax.data._tf import tf


def chunk_actions(actions, horizon: int, pad_mode: str = "hold", gripper_dims=(6,)):
    """actions [T, D] -> (chunks [T, H, D], action_is_pad [T, H]) as tf tensors."""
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
    return tf.where(pad_value_keep, tf.zeros_like(chunks), chunks), is_pad
