"""Tokenizer checkpoints: an orbax `CheckpointManager` directory with items `params` and `assets`.

    CKPT_DIR/<step>/params   the SDAT parameter tree (plain nested dict, float32)
    CKPT_DIR/<step>/assets   JSON: {"sdat_config": SDATConfig.to_dict(), "norm_stats": {...} | null,
                             "source": {...}}  (what produced it: conversion, training run)

Training runs write the same items (plus `train_state`) under `WORKDIR/checkpoints`, so
`load_tokenizer` accepts a checkpoint directory or a training workdir. Saves are atomic (orbax
writes to a temporary folder and renames it), so a half-written step is never restored.
"""

from __future__ import annotations

import pathlib
import shutil
import tempfile

import jax
import numpy as np
import orbax.checkpoint as ocp

from mint_jax import hub
from mint_jax.errors import MintError
from mint_jax.files import checkpoint_manager
from mint_jax.tokenizer.config import SDATConfig


class CheckpointError(MintError):
    pass


def _ocp():

    return ocp


def resolve_checkpoint_dir(path) -> pathlib.Path:
    """A manager directory: `path` itself, or `path/checkpoints` for a training workdir (`hf://` paths: the
    repository's folder in the Hub cache, `mint_jax/hub.py`)."""
    p = pathlib.Path(hub.resolve(str(path))).expanduser().resolve()
    if (p / "checkpoints").is_dir() and not any(c.name.isdigit() for c in p.iterdir()):
        p = p / "checkpoints"
    if not p.is_dir():
        raise CheckpointError(f"{p}: no such checkpoint directory")
    return p


def save_tokenizer(
    directory,
    params,
    cfg: SDATConfig,
    *,
    step: int = 0,
    norm_stats: dict | None = None,
    source: dict | None = None,
    overwrite: bool = False,
) -> pathlib.Path:
    """Write params + assets as `step` of a new (or, with `overwrite`, replaced) checkpoint dir."""

    ocp = _ocp()
    d = pathlib.Path(directory).expanduser().resolve()
    if d.exists() and (not d.is_dir() or any(d.iterdir())) and not overwrite:
        raise CheckpointError(f"{d}: exists and is not empty (pass --overwrite to replace it)")
    params = jax.tree_util.tree_map(lambda x: np.asarray(x, np.float32), params)
    assets = {"sdat_config": cfg.to_dict(), "norm_stats": norm_stats, "source": source or {}}
    # Write next to the target, then swap it in: a failed save leaves nothing at `d`, and an
    # overwrite only removes the old checkpoint once the new one is complete.
    d.parent.mkdir(parents=True, exist_ok=True)
    tmp = pathlib.Path(tempfile.mkdtemp(dir=d.parent, prefix=f".{d.name}.tmp-"))
    try:
        mgr = checkpoint_manager(tmp / "ckpt")
        mgr.save(step, args=ocp.args.Composite(params=ocp.args.StandardSave(params), assets=ocp.args.JsonSave(assets)))
        mgr.wait_until_finished()
        mgr.close()
        if d.exists():
            old = tmp / "old"
            d.rename(old)
        (tmp / "ckpt").rename(d)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return d


def load_tokenizer(path, step: int | None = None):
    """(params, SDATConfig, assets) from a checkpoint dir or training workdir (latest step by default)."""
    ocp = _ocp()
    d = resolve_checkpoint_dir(path)
    mgr = checkpoint_manager(d, create=False)
    steps = mgr.all_steps()
    if not steps:
        raise CheckpointError(f"{d}: no checkpoint steps found")
    step = mgr.latest_step() if step is None else step
    if step not in steps:
        raise CheckpointError(f"{d}: no step {step} (available: {sorted(steps)})")
    try:
        r = mgr.restore(step, args=ocp.args.Composite(params=ocp.args.StandardRestore(), assets=ocp.args.JsonRestore()))
    except Exception as e:  # orbax raises many types for damaged directories
        raise CheckpointError(f"{d}/{step}: cannot restore params/assets ({type(e).__name__}: {e})") from None
    finally:
        mgr.close()
    assets = dict(r["assets"])
    if "policy_config" in assets:  # its `params` are the policy's; they would pass for SDAT's until applied
        trained_with = (assets.get("source") or {}).get("tokenizer")
        raise CheckpointError(
            f"{d}/{step}: a policy checkpoint, not a tokenizer checkpoint"
            + (f" (its tokenizer: {trained_with})" if trained_with else "")
        )
    if "sdat_config" not in assets:
        raise CheckpointError(f"{d}/{step}/assets: no 'sdat_config' (not a tokenizer checkpoint?)")
    try:  # e.g. a field this version does not know (a checkpoint of another mint_jax version)
        cfg = SDATConfig.from_dict(assets["sdat_config"])
    except (MintError, TypeError, ValueError, KeyError) as e:
        raise CheckpointError(f"{d}/{step}/assets: unreadable sdat_config ({type(e).__name__}: {e})") from None
    return r["params"], cfg, assets
