"""The tf.data pipeline: determinism, mixing by weight, one-pass coverage, batch format, state
padding, configuration errors. Frame counts and values are checked against the independent raw read
in `tests/rlds_reference.py`."""

from __future__ import annotations

import collections
import itertools

import numpy as np
import pytest

from mint_jax.data import DataConfig, DatasetSpec, Loader
from mint_jax.errors import ConfigError
from tests import rlds_reference as ref
from tests.fixtures import rlds_path


def _spec(name, **kw):
    return DatasetSpec(str(rlds_path(name)), **kw)


def _loader(*specs, **kw):
    kw = {"normalization": "none", "horizon": 4, "batch_size": 8, "shuffle_buffer": 256, **kw}
    return Loader(DataConfig(datasets=tuple(specs), **kw), process_index=0, process_count=1)


def _take(loader, n):
    return list(itertools.islice(iter(loader), n))


def _n_frames(*names):
    return sum(len(e["actions"]) for n in names for e in ref.canonical(n).values())


MIX = lambda: (_spec(ref.LIBERO_10, weight=3.0), _spec(ref.LIBERO_SPATIAL, weight=1.0))  # noqa: E731


# ------------------------------------------------------------------------------ determinism


@pytest.fixture(scope="module")
def seeded_batches():
    kw = dict(shuffle=True, repeat=True, actions_only=False, image_size=(32, 32), batch_size=8)
    n = 5
    return (
        _take(_loader(*MIX(), seed=7, **kw), n),
        _take(_loader(*MIX(), seed=7, **kw), n),
        _take(_loader(*MIX(), seed=8, **kw), n),
    )


def _assert_batches_equal(a, b):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], dict):
            assert a[k].keys() == b[k].keys()
            for c in a[k]:
                np.testing.assert_array_equal(a[k][c], b[k][c], err_msg=f"{k}/{c}")
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_same_seed_same_batches(seeded_batches):
    first, second, _ = seeded_batches
    assert len(first) == len(second) == 5
    for a, b in zip(first, second):
        _assert_batches_equal(a, b)
    assert {"actions", "episode_id", "step", "images"} <= first[0].keys()
    assert any(b["images"]["primary"].any() for b in first)


def test_different_seed_different_order(seeded_batches):
    first, _, other = seeded_batches

    def order(bs):
        return [(e, int(s)) for b in bs for e, s in zip(b["episode_id"], b["step"])]

    assert order(first) != order(other)


def test_shuffle_actually_shuffles(seeded_batches):
    first, _, _ = seeded_batches
    steps = [int(s) for b in first for s in b["step"]]
    assert steps != sorted(steps)
    assert len({e for b in first for e in b["episode_id"]}) > 3, "frames from many episodes"


# --------------------------------------------------------------------------------- mixing


@pytest.mark.parametrize("weights,share", [((3.0, 1.0), 0.75), ((1.0, 3.0), 0.25)])
def test_mixing_by_weight(weights, share):
    specs = (_spec(ref.LIBERO_10, weight=weights[0]), _spec(ref.LIBERO_SPATIAL, weight=weights[1]))
    batches = _take(_loader(*specs, shuffle=True, repeat=True, actions_only=True, batch_size=256), 8)
    names = np.concatenate([b["dataset"] for b in batches])
    assert set(names.tolist()) == {b"liber_o10", b"libero_spatial"}
    frac = float(np.mean(names == b"liber_o10"))
    assert abs(frac - share) < 0.05, frac  # 2048 frames: binomial sd ~0.01


# ------------------------------------------------------------------------------- coverage


@pytest.mark.parametrize("shuffle", [False, True])
def test_one_pass_covers_every_frame_once(shuffle):
    loader = _loader(*MIX(), shuffle=shuffle, repeat=False, actions_only=True, batch_size=32)
    batches = list(loader)
    counts = collections.Counter(
        (d, e, int(s)) for b in batches for d, e, s in zip(b["dataset"], b["episode_id"], b["step"])
    )
    assert set(counts.values()) == {1}
    expected = {
        (ref.BUILDER_NAMES[n].encode(), eid, t)
        for n in ref.LIBEROS
        for eid, ep in ref.canonical(n).items()
        for t in range(len(ep["actions"]))
    }
    assert set(counts) == expected
    total = _n_frames(*ref.LIBEROS)
    assert sum(counts.values()) == total == 181 + 167
    sizes = [len(b["step"]) for b in batches]
    assert sizes == [32] * (total // 32) + ([total % 32] if total % 32 else [])  # last partial kept


def test_one_pass_bridge_val_split():
    loader = _loader(_spec(ref.BRIDGE, split="val"), shuffle=False, repeat=False, actions_only=True)
    frames = ref.frames_of(loader)
    assert len(frames) == sum(len(e["actions"]) for e in ref.canonical(ref.BRIDGE, "val").values())
    assert {e for (_, e, _) in frames} == set(ref.canonical(ref.BRIDGE, "val"))


def test_repeat_loops_past_one_epoch():
    total = _n_frames(ref.LIBERO_SPATIAL)
    batches = _take(
        _loader(_spec(ref.LIBERO_SPATIAL), shuffle=False, repeat=True, actions_only=True, batch_size=64),
        2 * total // 64 + 1,
    )
    assert all(len(b["step"]) == 64 for b in batches)
    keys = collections.Counter((e, int(s)) for b in batches for e, s in zip(b["episode_id"], b["step"]))
    assert len(keys) == total and max(keys.values()) >= 2


# --------------------------------------------------------------------------------- format


def _check_format(b, bsz, h, s_dim, cams=None, size=None):
    expected = {"dataset", "episode_id", "language", "step", "episode_length", "state", "actions", "action_is_pad"} | (
        {"images", "image_masks"} if cams else set()
    )
    assert set(b) == expected
    for k in ("dataset", "episode_id", "language"):
        assert b[k].shape == (bsz,) and all(isinstance(v, bytes) for v in b[k]), k
    for k in ("step", "episode_length"):
        assert b[k].dtype == np.int32 and b[k].shape == (bsz,), k
    assert b["state"].dtype == np.float32 and b["state"].shape == (bsz, s_dim)
    assert b["actions"].dtype == np.float32 and b["actions"].shape == (bsz, h, 7)
    assert b["action_is_pad"].dtype == np.bool_ and b["action_is_pad"].shape == (bsz, h)
    if cams:
        assert set(b["images"]) == set(b["image_masks"]) == set(cams)
        for c in cams:
            assert b["images"][c].dtype == np.uint8 and b["images"][c].shape == (bsz, *size, 3)
            assert b["image_masks"][c].dtype == np.bool_ and b["image_masks"][c].shape == (bsz,)


def test_batch_format_with_images():
    loader = _loader(
        _spec(ref.LIBERO_10),
        horizon=5,
        batch_size=6,
        actions_only=False,
        cameras=("primary", "wrist"),
        image_size=(48, 64),
        shuffle=True,
        repeat=True,
        normalization="quantile",
    )
    for b in _take(loader, 2):
        _check_format(b, 6, 5, 8, ("primary", "wrist"), (48, 64))
        assert b["image_masks"]["primary"].all() and b["image_masks"]["wrist"].all()
    assert loader.local_batch_size == 6


def test_batch_format_actions_only():
    for b in _take(
        _loader(_spec(ref.BRIDGE), horizon=3, batch_size=5, actions_only=True, shuffle=False, repeat=True), 2
    ):
        _check_format(b, 5, 3, 7)


def test_step_and_episode_length_values():
    frames = ref.frames_of(_loader(_spec(ref.BRIDGE), shuffle=False, repeat=False, actions_only=True, batch_size=64))
    canon = ref.canonical(ref.BRIDGE)
    for (d, eid, t), f in frames.items():
        assert d == b"bridge_dataset"
        assert f["episode_length"] == len(canon[eid]["actions"]) and 0 <= t < f["episode_length"]
        assert f["language"] == canon[eid]["language"][t]
        np.testing.assert_array_equal(f["state"], canon[eid]["state"][t])


# ---------------------------------------------------------------------------- state padding


@pytest.mark.parametrize("state_dim", [8, 10])
def test_state_padding_bridge_plus_libero(state_dim):
    loader = _loader(
        _spec(ref.BRIDGE),
        _spec(ref.LIBERO_10),
        state_dim=state_dim,
        shuffle=False,
        repeat=False,
        actions_only=True,
        batch_size=64,
    )
    assert loader.state_dim == state_dim
    frames = ref.frames_of(loader)
    assert len(frames) == _n_frames(ref.BRIDGE, ref.LIBERO_10)
    seen = set()
    for (d, eid, t), f in frames.items():
        name = ref.BRIDGE if d == b"bridge_dataset" else ref.LIBERO_10
        seen.add(name)
        raw_state = ref.canonical(name)[eid]["state"][t]
        assert f["state"].shape == (state_dim,)
        np.testing.assert_array_equal(f["state"][: len(raw_state)], raw_state)
        assert np.all(f["state"][len(raw_state) :] == 0.0)
    assert seen == {ref.BRIDGE, ref.LIBERO_10}


def test_state_padding_with_normalization_pads_after_normalizing():
    loader = _loader(
        _spec(ref.BRIDGE),
        _spec(ref.LIBERO_10),
        state_dim=8,
        shuffle=False,
        repeat=False,
        actions_only=True,
        batch_size=64,
        normalization="quantile",
    )
    b = next(iter(loader))
    bridge = b["dataset"] == b"bridge_dataset"
    assert bridge.any() and (~bridge).any()
    assert np.all(b["state"][bridge, 7] == 0.0)  # the padded dim stays exactly zero
    assert np.abs(b["state"]).max() <= 1.0


def test_mixed_state_dims_need_state_dim():
    with pytest.raises(ConfigError, match="state_dim"):
        _loader(_spec(ref.BRIDGE), _spec(ref.LIBERO_10), actions_only=True)


@pytest.mark.parametrize("state_dim", [7, 0])
def test_state_dim_too_small(state_dim):
    """A state_dim below a dataset's state size (or a meaningless 0) is a configuration error."""
    with pytest.raises(ConfigError, match="state_dim"):
        _loader(_spec(ref.BRIDGE), _spec(ref.LIBERO_10), state_dim=state_dim, actions_only=True)


# ------------------------------------------------------------------------- config validation


@pytest.mark.parametrize(
    "field,value,match",
    [
        ("normalization", "minmax", "normalization"),
        ("pad_mode", "edge", "pad_mode"),
        ("short_episodes", "skip", "short_episodes"),
        ("horizon", 0, "horizon"),
        ("horizon", -3, "horizon"),
        ("batch_size", 0, "batch_size"),
    ],
)
def test_config_rejects_bad_values(field, value, match):
    with pytest.raises(ConfigError, match=match) as e:
        DataConfig(datasets=(DatasetSpec("/nowhere"),), **{field: value})
    assert str(value) in str(e.value)


def test_config_rejects_empty_datasets_and_bad_weights():
    with pytest.raises(ConfigError, match="empty"):
        DataConfig(datasets=())
    for w in (0.0, -1.0):
        with pytest.raises(ConfigError, match="weight"):
            DataConfig(datasets=(DatasetSpec("/a"), DatasetSpec("/b", weight=w)))


def test_config_replace_validates():
    cfg = DataConfig(datasets=(DatasetSpec("/a"),))
    assert cfg.replace(horizon=4).horizon == 4
    with pytest.raises(ConfigError, match="pad_mode"):
        cfg.replace(pad_mode="nope")


def test_loader_rejects_indivisible_batch():
    cfg = DataConfig(datasets=(_spec(ref.LIBERO_10),), batch_size=8, normalization="none", actions_only=True)
    with pytest.raises(ConfigError, match="divisible"):
        Loader(cfg, process_index=0, process_count=3)


def test_loader_rejects_unknown_layout_and_generic_without_keys():
    with pytest.raises(ConfigError, match="unknown layout"):
        _loader(_spec(ref.LIBERO_10, layout="droid"), actions_only=True)
    with pytest.raises(ConfigError, match="generic"):
        _loader(_spec(ref.LIBERO_10, layout="generic"), actions_only=True)


def test_streams_make_batches_independent_of_the_host_count():
    """With a fixed number of streams, host 0 + host 1 of 2 yield exactly the rows one host yields."""
    spec = _spec("libero_10_no_noops")
    kw = dict(batch_size=8, horizon=4, actions_only=True, streams=2, shuffle_buffer=64, seed=3)
    one = Loader(DataConfig(datasets=(spec,), **kw), process_index=0, process_count=1)
    two = [Loader(DataConfig(datasets=(spec,), **kw), process_index=i, process_count=2) for i in range(2)]
    for b1, b2a, b2b in itertools.islice(zip(one, *two), 5):
        assert len(b2a["actions"]) == len(b2b["actions"]) == 4
        np.testing.assert_array_equal(b1["actions"], np.concatenate([b2a["actions"], b2b["actions"]]))
        assert list(b1["episode_id"]) == list(b2a["episode_id"]) + list(b2b["episode_id"])
    # the default (one stream per host) is the per-host share reading
    with pytest.raises(ConfigError, match="streams=3 must be >= 1 and divide batch_size 8"):
        DataConfig(datasets=(spec,), batch_size=8, streams=3)
    with pytest.raises(ConfigError, match="streams=2 is not divisible by the 4 processes"):
        Loader(DataConfig(datasets=(spec,), **{**kw, "streams": 2}), process_index=0, process_count=4)
