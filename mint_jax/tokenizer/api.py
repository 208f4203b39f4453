"""A loaded tokenizer: params + config with jitted encode / decode, and raw-output helpers.

    tok = Tokenizer.load(CKPT_DIR)            # or Tokenizer(params, cfg)
    idx = tok.encode(actions)                 # [K x (B, n_k) int32]
    actions = tok.decode(idx)                 # (B, H, D); grippers as cfg.layout.gripper_values
    parts = tok.partials(idx)                 # [K x (B, H, D)] cumulative partial reconstructions
    tf_in = tok.teacher_forcing_inputs(idx)   # (B, n_2 + ... + n_K, C): the policy's inputs

Inputs are checked (shape against the checkpoint, finiteness) with errors that say what is wrong.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mint_jax.errors import MintError
from mint_jax.tokenizer.checkpoint import load_tokenizer
from mint_jax.tokenizer.config import SDATConfig
from mint_jax.tokenizer.model import SDAT


class TokenizerInputError(MintError):
    pass


def raw_to_actions(cfg: SDATConfig, raw):
    """Raw decoder output (..., O) -> actions (..., D) in the layout's dim order; each gripper is
    `gripper_values[argmax(logits)]` (reference: -1/+1)."""
    if not cfg.patchwise:
        return raw
    lay = cfg.layout
    n = len(lay.continuous_dims)
    cols = [None] * lay.action_dim
    for j, d in enumerate(lay.continuous_dims):
        cols[d] = raw[..., j]
    lo, hi = lay.gripper_values
    for i, d in enumerate(lay.grippers):
        logits = raw[..., n + 2 * i : n + 2 * i + 2]
        cols[d] = jnp.where(jnp.argmax(logits, axis=-1) == 1, hi, lo).astype(raw.dtype)
    return jnp.stack(cols, axis=-1)


def continuous_part(cfg: SDATConfig, raw):
    """Raw output -> its continuous channels (the `xhat_s{k}` of the decode command)."""
    return raw[..., : len(cfg.layout.continuous_dims)] if cfg.patchwise else raw


class Tokenizer:
    def __init__(self, params, cfg: SDATConfig, *, dtype=jnp.float32, assets: dict | None = None):
        self.params, self.cfg, self.assets = params, cfg, assets or {}
        self.model = SDAT(cfg, dtype=dtype)

    @staticmethod
    def load(path, step: int | None = None, **kw) -> Tokenizer:

        params, cfg, assets = load_tokenizer(path, step)
        return Tokenizer(params, cfg, assets=assets, **kw)

    # -------------------------------------------------------------- checks
    def check_actions(self, actions, name: str = "actions") -> np.ndarray:
        a = np.asarray(actions)
        cfg = self.cfg
        if a.ndim == 2:
            a = a[None]
        if a.ndim != 3 or a.shape[1:] != (cfg.horizon, cfg.action_dim):
            raise TokenizerInputError(
                f"{name} have shape {tuple(np.shape(actions))}; this tokenizer "
                f"takes (B, {cfg.horizon}, {cfg.action_dim}) (horizon {cfg.horizon}, "
                f"action dim {cfg.action_dim})"
            )
        if not np.issubdtype(a.dtype, np.floating):
            a = a.astype(np.float32)
        bad = ~np.isfinite(a)
        if bad.any():
            b, t, d = np.argwhere(bad)[0]
            raise TokenizerInputError(
                f"{name} contain {int(bad.sum())} non-finite value(s) (NaN/inf), first at chunk {b}, step {t}, dim {d}"
            )
        return a.astype(np.float32)

    def check_indices(self, idx_list, name: str = "tokens") -> list[np.ndarray]:
        cfg = self.cfg
        if len(idx_list) != cfg.num_scales:
            raise TokenizerInputError(
                f"{name}: {len(idx_list)} scales given, the tokenizer has {cfg.num_scales} {cfg.scales}"
            )
        out = []
        for k, (idx, n) in enumerate(zip(idx_list, cfg.scales)):
            idx = np.asarray(idx)
            if idx.ndim != 2 or idx.shape[1] != n:
                raise TokenizerInputError(f"{name}: idx_s{k + 1} has shape {idx.shape}, expected (B, {n})")
            if idx.min(initial=0) < 0 or idx.max(initial=0) >= cfg.codebook_size:
                raise TokenizerInputError(f"{name}: idx_s{k + 1} has values outside [0, {cfg.codebook_size})")
            out.append(idx.astype(np.int32))
        if len({i.shape[0] for i in out}) != 1:
            raise TokenizerInputError(f"{name}: scales have different batch sizes {[i.shape[0] for i in out]}")
        return out

    # -------------------------------------------------------------- jitted pieces
    def _jitted(self, method):
        """`SDAT.<method>` applied to this tokenizer's params, jitted once per method."""
        cache = self.__dict__.setdefault("_jit_cache", {})
        if method not in cache:
            cache[method] = jax.jit(lambda p, x: self.model.apply({"params": p}, x, method=method))
        return cache[method]

    # -------------------------------------------------------------- API
    def encode(self, actions) -> list:
        return self._jitted(SDAT.encode)(self.params, jnp.asarray(self.check_actions(actions)))

    def decode_raw(self, idx_list):
        return self._jitted(SDAT.decode_indices)(self.params, [jnp.asarray(i) for i in self.check_indices(idx_list)])

    def decode(self, idx_list):
        return raw_to_actions(self.cfg, self.decode_raw(idx_list))

    def partials_raw(self, idx_list) -> list:
        return self._jitted(SDAT.partial_reconstructions)(
            self.params, [jnp.asarray(i) for i in self.check_indices(idx_list)]
        )

    def partials(self, idx_list) -> list:
        return [raw_to_actions(self.cfg, x) for x in self.partials_raw(idx_list)]

    def teacher_forcing_inputs(self, idx_list):
        return self._jitted(SDAT.teacher_forcing_inputs)(
            self.params, [jnp.asarray(i) for i in self.check_indices(idx_list)]
        )
