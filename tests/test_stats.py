"""Normalisation statistics (`mint_jax.data.stats`) against an independent numpy computation.

The expected frames are the canonical frames built from the raw records by `tests/rlds_reference.py`
(documented conventions, no mint_jax reader); the expected statistics are plain numpy: mean,
population std, np.quantile at 0.01 / 0.99, per dimension over all frames, in float64.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mint_jax.data.config import DatasetSpec
from mint_jax.data.dataset import open_dataset
from mint_jax.data.normalize import NormStats
from mint_jax.data.stats import compute_norm_stats
from mint_jax.errors import DataError
from tests import rlds_reference as ref
from tests.fixtures import fixture_path, rlds_path

FIELDS = ("mean", "std", "q01", "q99")


def _expected(frames: np.ndarray) -> dict:
    x = np.asarray(frames, np.float64)
    return {
        "mean": x.mean(axis=0),
        "std": np.sqrt(((x - x.mean(axis=0)) ** 2).mean(axis=0)),
        "q01": np.quantile(x, 0.01, axis=0),
        "q99": np.quantile(x, 0.99, axis=0),
    }


def _assert_stats(stats, frames: np.ndarray):
    exp = _expected(frames)
    for k in FIELDS:
        got = np.asarray(getattr(stats, k))
        assert got.shape == (frames.shape[1],), k
        np.testing.assert_allclose(got, exp[k], rtol=1e-6, atol=1e-9, err_msg=k)


def _open(name, split="train"):
    return open_dataset(DatasetSpec(str(rlds_path(name)), split=split))


CASES = [
    ((ref.BRIDGE,), "train"),
    ((ref.BRIDGE,), "val"),
    ((ref.LIBERO_10,), "train"),
    ((ref.LIBERO_SPATIAL,), "train"),
    ((ref.LIBERO_10, ref.LIBERO_SPATIAL), "train"),
]


@pytest.fixture(scope="module", params=CASES, ids=["+".join(n) + f"-{s}" for n, s in CASES])
def case(request):
    names, split = request.param
    stats = compute_norm_stats([_open(n, split) for n in names], progress=False)
    return names, split, stats


def test_stats_match_independent_numpy(case):
    names, split, stats = case
    state, actions = ref.all_frames(names, split)
    _assert_stats(stats.actions, actions)
    _assert_stats(stats.state, state)
    assert stats.metadata["num_frames"] == len(actions)
    assert stats.actions.dim == 7 and stats.state.dim == state.shape[1]


def test_bridge_stats_see_binary_gripper_and_no_null_step():
    """Bridge's stats are over canonical frames: binarised gripper, last null step dropped."""
    stats = compute_norm_stats([_open(ref.BRIDGE)], progress=False)
    raw_frames = sum(len(r["action"]) for r in ref.raw_episodes(ref.BRIDGE))
    assert stats.metadata["num_frames"] == raw_frames - len(ref.raw_episodes(ref.BRIDGE))
    _, actions = ref.all_frames([ref.BRIDGE])
    p_open = actions[:, 6].mean()
    assert stats.actions.mean[6] == pytest.approx(p_open, rel=1e-6)
    assert stats.actions.std[6] == pytest.approx(np.sqrt(p_open * (1 - p_open)), rel=1e-6)


def test_libero_gripper_stats_in_canonical_convention():
    stats = compute_norm_stats([_open(ref.LIBERO_10)], progress=False)
    raw = np.concatenate([r["action"] for r in ref.raw_episodes(ref.LIBERO_10)])
    assert stats.actions.mean[6] == pytest.approx(float(np.mean(raw[:, 6] == -1.0)), rel=1e-6)
    assert 0.0 <= stats.actions.q01[6] <= stats.actions.q99[6] <= 1.0


def test_same_state_dim_datasets_pool_all_frames():
    a = compute_norm_stats([_open(ref.LIBERO_10)], progress=False)
    b = compute_norm_stats([_open(ref.LIBERO_SPATIAL)], progress=False)
    both = compute_norm_stats([_open(ref.LIBERO_10), _open(ref.LIBERO_SPATIAL)], progress=False)
    n10 = sum(len(e["actions"]) for e in ref.canonical(ref.LIBERO_10).values())
    nsp = sum(len(e["actions"]) for e in ref.canonical(ref.LIBERO_SPATIAL).values())
    assert both.metadata["num_frames"] == n10 + nsp == 181 + 167
    # Frame-weighted pooling: the pooled mean is the frame-weighted mean of the two.
    pooled_mean = (n10 * a.actions.mean + nsp * b.actions.mean) / (n10 + nsp)
    np.testing.assert_allclose(both.actions.mean, pooled_mean, rtol=1e-9, atol=1e-12)
    assert not np.allclose(both.state.q99, a.state.q99) or not np.allclose(both.state.q01, a.state.q01)
    assert [d["name"] for d in both.metadata["datasets"]] == ["liber_o10", "libero_spatial"]


def test_different_state_dims_raise():
    with pytest.raises(DataError, match="state sizes differ") as e:
        compute_norm_stats([_open(ref.BRIDGE), _open(ref.LIBERO_10)], progress=False)
    msg = str(e.value)
    assert "bridge_dataset" in msg and "libero_10_no_noops" in msg  # names both datasets
    assert "7" in msg and "8" in msg


def test_save_writes_openpi_layout_and_load_round_trips(tmp_path):
    stats = compute_norm_stats([_open(ref.LIBERO_SPATIAL)], progress=False)
    path = tmp_path / "assets" / "robot" / "norm_stats.json"
    stats.save(path)
    assert sorted(p.name for p in path.parent.iterdir()) == ["norm_stats.json"]  # no temp files left
    d = json.loads(path.read_text())
    assert set(d) <= {"norm_stats", "metadata"} and "norm_stats" in d
    assert set(d["norm_stats"]) == {"actions", "state"}
    for key, dim in (("actions", 7), ("state", 8)):
        entry = d["norm_stats"][key]
        assert set(entry) == set(FIELDS)
        for k in FIELDS:
            assert isinstance(entry[k], list) and len(entry[k]) == dim
            assert all(isinstance(v, float) for v in entry[k])
            np.testing.assert_array_equal(np.asarray(entry[k]), getattr(getattr(stats, key), k))
    back = NormStats.load(path)
    for key in ("actions", "state"):
        for k in FIELDS:
            got, want = getattr(getattr(back, key), k), getattr(getattr(stats, key), k)
            assert got.dtype == np.float64
            np.testing.assert_array_equal(got, want)  # exact: JSON floats round-trip float64
    assert back.metadata == json.loads(json.dumps(stats.metadata))


def test_load_reads_openpi_written_norm_stats():
    path = fixture_path(
        "openpi_pi05_tiny",
        "checkpoints",
        "pi05_tiny_fixture",
        "fixture",
        "0",
        "assets",
        "fixture_robot",
        "norm_stats.json",
    )
    raw = json.loads(path.read_text())["norm_stats"]
    ns = NormStats.load(path)
    assert ns.state.dim == 8 and ns.actions.dim == 7
    for key in ("actions", "state"):
        for k in FIELDS:
            np.testing.assert_array_equal(getattr(getattr(ns, key), k), np.asarray(raw[key][k]))
