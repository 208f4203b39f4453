"""Normalisation statistics over all frames of one or more datasets (`mint data stats`)."""

from __future__ import annotations

import numpy as np

from mint_jax.data.dataset import OpenedDataset, canonical_episodes, iterate_numpy
from mint_jax.data.normalize import NormStats, Stats
from mint_jax.data.standardize import gripper_dims
from mint_jax.errors import DataError


def collect_frames(datasets: list[OpenedDataset], *, progress: bool = True):
    """All canonical (state, actions) frames as float32 arrays, with a progress bar over episodes."""
    from tqdm.auto import tqdm

    dims = {d.name: d.state_dim for d in datasets}
    adims = {d.name: d.layout.action_dim for d in datasets}
    if len(set(adims.values())) > 1:
        raise DataError(
            f"action sizes differ across datasets ({adims}); one statistics file needs one action layout",
            path=", ".join(str(d.source.directory) for d in datasets),
        )
    if len(set(dims.values())) > 1:
        raise DataError(
            f"state sizes differ across datasets ({dims}); one statistics file needs one "
            "state size: compute statistics per dataset",
            path=", ".join(str(d.source.directory) for d in datasets),
        )
    states, actions, n_frames = [], [], 0
    total = sum(d.source.num_episodes for d in datasets)
    with tqdm(total=total, desc="norm stats", unit="ep", disable=not progress) as bar:
        for d in datasets:
            eps = canonical_episodes(d, with_images=False)
            for ep in iterate_numpy(eps, d.source.files, d.source.directory):
                states.append(ep["state"])
                actions.append(ep["actions"])
                n_frames += len(ep["actions"])
                bar.update(1)
                bar.set_postfix(frames=n_frames)
    if n_frames == 0:
        raise DataError(
            "empty dataset: no frames to compute statistics over",
            path=", ".join(str(d.source.directory) for d in datasets),
        )
    return np.concatenate(states), np.concatenate(actions)


def compute_norm_stats(
    datasets: list[OpenedDataset], *, state_min_range: float = 0.0, progress: bool = True
) -> NormStats:
    """mean/std/q01/q99 per dimension of canonical state and actions, over every frame; state quantile
    ranges narrower than `state_min_range` are widened to it (`Stats.of`)."""
    state, actions = collect_frames(datasets, progress=progress)
    meta = {
        "datasets": [
            {
                "name": d.name,
                "path": str(d.source.directory),
                "split": d.source.split,
                "layout": d.layout.name,
                "episodes": d.source.num_episodes,
            }
            for d in datasets
        ],
        "num_frames": int(actions.shape[0]),
        "action_convention": f"{datasets[0].layout.action_names} (mint_jax canonical)",
        "binary_action_dims": list(gripper_dims(actions.shape[1])),
        "state_min_range": float(state_min_range),
    }
    return NormStats(actions=Stats.of(actions), state=Stats.of(state, state_min_range), metadata=meta)
