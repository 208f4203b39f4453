"""The normalisation statistics a training run owns: one `NormStats` for its whole data mixture.

    stats, why = run_norm_stats(cfg.data, resumed=workdir_or_None)            # tokenizer and policy runs
    stats, why = run_norm_stats(cfg.data, resumed=None, upstream=tok_assets)  # a policy may reuse its tokenizer's
    asset = norm_stats_asset(cfg.data, stats)                                 # what a checkpoint records

Order: the run's own `WORKDIR/norm_stats.json` when resuming; else the file the datasets name
(`--norm-stats FILE`; every dataset must name the same one, or none); else, for a policy, the statistics of
the checkpoint it builds on (its tokenizer, or the `--init-from` policy) when that run was trained on exactly
these datasets (the same values, without another pass over the data); else computed now over all the
datasets together. So a policy fine-tuned on LIBERO from a Bridge-pretrained checkpoint normalises with
LIBERO's statistics, and inference and the server (which read the checkpoint's `norm_stats` asset) do too.
"""

from __future__ import annotations

import pathlib

from mint_jax import hub
from mint_jax.data.config import DataConfig
from mint_jax.data.normalize import NormStats, stats_from_asset
from mint_jax.errors import ConfigError


def run_norm_stats(
    dcfg: DataConfig, resumed: pathlib.Path | None = None, *, upstream: dict | None = None, progress: bool = True
) -> tuple[NormStats | None, str]:
    """(the run's statistics or None with normalization 'none', where they came from, for the log)."""
    if dcfg.normalization == "none":
        return None, "none (normalization 'none')"
    if resumed is not None and (resumed / "norm_stats.json").exists():
        return NormStats.load(resumed / "norm_stats.json"), f"the run's own ({resumed / 'norm_stats.json'})"
    files = {s.norm_stats for s in dcfg.datasets}
    if len(files) > 1:
        raise ConfigError(
            f"the datasets name different norm_stats files {sorted(map(str, files))}: a run normalises its whole "
            "mixture one way; compute joint statistics with `mint data stats --dataset A --dataset B --out FILE` "
            "and pass --norm-stats FILE"
        )
    (path,) = files
    if path:
        return NormStats.load(path), f"the datasets' file {path}"
    if upstream:
        st = stats_from_asset(upstream.get("norm_stats"))
        if st is not None and _trained_on(upstream) == _dataset_keys(dcfg):
            return st, f"{upstream.get('_where', 'the upstream checkpoint')}'s (trained on the same datasets)"
    from mint_jax.data.dataset import open_dataset  # TensorFlow: only where the data is read
    from mint_jax.data.stats import compute_norm_stats

    print(
        "mint: computing normalisation statistics over "
        f"{', '.join(s.path for s in dcfg.datasets)} (precompute with `mint data stats`)"
    )
    st = compute_norm_stats(
        [open_dataset(s) for s in dcfg.datasets], state_min_range=dcfg.state_min_range, progress=progress
    )
    return st, "computed over this run's datasets"


def norm_stats_asset(dcfg: DataConfig, stats: NormStats | None) -> dict | None:
    """What a checkpoint's assets record: the mode and the openpi-layout statistics."""
    if stats is None:
        return None
    return {
        "normalization": dcfg.normalization,
        "clip_normalized": dcfg.clip_normalized,
        "norm_stats": {"actions": stats.actions.to_json(), "state": stats.state.to_json()},
        "metadata": stats.metadata,
    }


def _key(path: str) -> str:
    return path if hub.is_hub(path) else str(pathlib.Path(path).expanduser().resolve())


def _dataset_keys(dcfg: DataConfig) -> tuple:
    specs = sorted((_key(s.path), s.split, s.include, s.exclude) for s in dcfg.datasets)
    return tuple(specs), dcfg.state_min_range


def _trained_on(assets: dict):
    """The dataset keys of the run that made a checkpoint (its assets' source config), None if unknown (e.g. a
    converted checkpoint)."""
    data = ((assets.get("source") or {}).get("config") or {}).get("data") or {}
    try:
        specs = sorted(
            (_key(s["path"]), s.get("split"), tuple(s.get("include") or ()), tuple(s.get("exclude") or ()))
            for s in data["datasets"]
        )
        return tuple(specs), data.get("state_min_range")
    except (KeyError, TypeError):
        return None
