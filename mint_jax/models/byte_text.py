"""Byte-level text: the instruction's UTF-8 bytes as token ids (vocabulary 256 + pad), learned embedding.

No vocabulary file and no pretrained weights, so it is the default for runs from scratch. Ids are
`byte + 1`; 0 is padding. `encode_texts` runs on the host (numpy), the embedding inside `jit`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mint_jax.errors import MintError

VOCAB = 257


class PromptTooLongError(MintError):
    pass


def _as_str(t) -> str:
    return t.decode("utf-8") if isinstance(t, (bytes, np.bytes_)) else str(t)


def encode_texts(texts: Sequence, max_len: int) -> tuple[np.ndarray, np.ndarray]:
    """-> ids (B, max_len) int32, mask (B, max_len) bool. A text longer than `max_len` bytes raises."""
    ids = np.zeros((len(texts), max_len), np.int32)
    for i, t in enumerate(texts):
        b = _as_str(t).strip().encode("utf-8")
        if len(b) > max_len:
            raise PromptTooLongError(
                f"language instruction {i} is {len(b)} bytes, the policy's context "
                f"holds max_text_len={max_len}: {_as_str(t)[:80]!r}"
            )
        ids[i, : len(b)] = np.frombuffer(b, np.uint8).astype(np.int32) + 1
    return ids, ids > 0
