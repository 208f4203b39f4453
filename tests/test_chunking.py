"""Action chunks at episode boundaries, through the real pipeline, against the canonical episodes.

Expected chunks come from `tests/rlds_reference.py` (canonical episodes from the raw records):
chunk[t, i] = a[t + i] for t + i < T; past the end: 'hold' = zero motion + last gripper,
'repeat' = last action, 'zero' = zeros; action_is_pad[t, i] = (t + i >= T).
"""

from __future__ import annotations

import pathlib

import numpy as np
import pytest

from mint_jax.data import DataConfig, DatasetSpec, Loader
from mint_jax.errors import DataError
from tests import rlds_reference as ref
from tests.fixtures import rlds_path


def _frames(name, horizon, pad_mode="hold", short="error", batch_size=64):
    cfg = DataConfig(
        datasets=(DatasetSpec(str(rlds_path(name))),),
        horizon=horizon,
        batch_size=batch_size,
        normalization="none",
        actions_only=True,
        shuffle=False,
        repeat=False,
        pad_mode=pad_mode,
        short_episodes=short,
    )
    return ref.frames_of(Loader(cfg, process_index=0, process_count=1))


def _check_chunks(name, frames, horizon, pad_mode, episodes=None):
    canon = ref.canonical(name)
    episodes = set(canon) if episodes is None else set(episodes)
    assert {eid for (_, eid, _) in frames} == episodes
    assert len(frames) == sum(len(canon[e]["actions"]) for e in episodes)
    n_pad = 0
    for (_, eid, t), f in frames.items():
        a = canon[eid]["actions"]
        T = len(a)
        assert f["episode_length"] == T
        assert f["actions"].shape == (horizon, 7) and f["action_is_pad"].shape == (horizon,)
        chunk, is_pad = ref.chunk_reference(a, t, horizon, pad_mode)
        np.testing.assert_array_equal(f["action_is_pad"], np.arange(t, t + horizon) >= T)
        np.testing.assert_array_equal(f["action_is_pad"], is_pad)
        real = min(horizon, T - t)
        np.testing.assert_array_equal(f["actions"][:real], a[t : t + horizon], err_msg=f"{eid} t={t}")
        np.testing.assert_array_equal(f["actions"], chunk, err_msg=f"{eid} t={t} pad={pad_mode}")
        n_pad += int(is_pad.sum())
    assert n_pad > 0
    return n_pad


@pytest.mark.parametrize("pad_mode", ["hold", "repeat", "zero"])
@pytest.mark.parametrize("name", [ref.LIBERO_10, ref.BRIDGE])
def test_chunks_and_padding(name, pad_mode):
    h = 8
    _check_chunks(name, _frames(name, h, pad_mode), h, pad_mode)


def test_hold_padding_semantics_explicitly():
    """'hold': motion deltas exactly 0, gripper = the episode's last (canonical) gripper value."""
    h = 6
    frames = _frames(ref.BRIDGE, h, "hold")
    canon = ref.canonical(ref.BRIDGE)
    for (_, eid, _t), f in frames.items():
        pad = f["action_is_pad"]
        if not pad.any():
            continue
        a = canon[eid]["actions"]
        assert np.all(f["actions"][pad, :6] == 0.0)
        # Bridge: the held gripper is that of the last kept step, not the dropped null step's 0.
        assert np.all(f["actions"][pad, 6] == a[-1, 6]) and a[-1, 6] == 1.0
    last = [f for (_, eid, t), f in frames.items() if t == len(canon[eid]["actions"]) - 1]
    assert len(last) == len(canon)
    for f in last:  # at the last step only the first entry is real
        np.testing.assert_array_equal(f["action_is_pad"], [False] + [True] * (h - 1))


def test_repeat_and_zero_semantics_explicitly():
    h = 5
    canon = ref.canonical(ref.LIBERO_SPATIAL)
    rep, zero = _frames(ref.LIBERO_SPATIAL, h, "repeat"), _frames(ref.LIBERO_SPATIAL, h, "zero")
    assert rep.keys() == zero.keys()
    for key, f in rep.items():
        pad = f["action_is_pad"]
        np.testing.assert_array_equal(pad, zero[key]["action_is_pad"])
        a = canon[key[1]]["actions"]
        np.testing.assert_array_equal(f["actions"][pad], np.broadcast_to(a[-1], (pad.sum(), 7)))
        assert np.all(zero[key]["actions"][pad] == 0.0)
        np.testing.assert_array_equal(f["actions"][~pad], zero[key]["actions"][~pad])


def test_horizon_one_has_no_padding():
    frames = _frames(ref.LIBERO_10, 1)
    canon = ref.canonical(ref.LIBERO_10)
    assert len(frames) == sum(len(e["actions"]) for e in canon.values())
    for (_, eid, t), f in frames.items():
        assert not f["action_is_pad"].any()
        np.testing.assert_array_equal(f["actions"][0], canon[eid]["actions"][t])


# --------------------------------------------------------------------------- short episodes

H_LONG = 30  # longer than the shortest LIBERO-10 fixture episodes (23, 24 steps)


def _short_and_long(name, h):
    canon = ref.canonical(name)
    short = {e for e, ep in canon.items() if len(ep["actions"]) < h}
    return short, set(canon) - short


def test_fixture_has_short_episodes():
    short, long_ = _short_and_long(ref.LIBERO_10, H_LONG)
    assert short and long_


def test_short_episodes_drop():
    short, long_ = _short_and_long(ref.LIBERO_10, H_LONG)
    frames = _frames(ref.LIBERO_10, H_LONG, short="drop")
    assert not {eid for (_, eid, _) in frames} & short
    _check_chunks(ref.LIBERO_10, frames, H_LONG, "hold", episodes=long_)


@pytest.mark.parametrize("pad_mode", ["hold", "repeat", "zero"])
def test_short_episodes_pad(pad_mode):
    short, _ = _short_and_long(ref.LIBERO_10, H_LONG)
    frames = _frames(ref.LIBERO_10, H_LONG, pad_mode, short="pad")
    _check_chunks(ref.LIBERO_10, frames, H_LONG, pad_mode)
    canon = ref.canonical(ref.LIBERO_10)
    for eid in short:  # even step 0 of a short episode is padded
        f = frames[(b"liber_o10", eid, 0)]
        assert f["action_is_pad"].sum() == H_LONG - len(canon[eid]["actions"])


def _short_error():
    with pytest.raises(DataError) as e:
        _frames(ref.LIBERO_10, H_LONG, short="error")
    return e.value


def test_short_episodes_error_names_episode_and_file():
    short, _ = _short_and_long(ref.LIBERO_10, H_LONG)
    err = _short_error()
    assert err.episode in {s.decode() for s in short}
    file_name = err.episode.split("__")[0]
    assert err.path is not None and pathlib.Path(err.path).name == file_name
    assert pathlib.Path(err.path).is_file()
    assert pathlib.Path(err.path).parent == rlds_path(ref.LIBERO_10) / "1.0.0"
    msg = str(err)
    assert err.episode in msg and err.path in msg
    n = len(ref.canonical(ref.LIBERO_10)[err.episode.encode()]["actions"])
    assert f"{n} steps" in msg and f"H={H_LONG}" in msg


def test_short_episodes_error_message_is_readable():
    """The message is for users: TF's escaping of quotes must not leak into it (\\'drop\\')."""
    msg = str(_short_error())
    assert "short_episodes='drop' or 'pad'" in msg, msg
    assert "\\" not in msg, msg


def test_short_episodes_error_not_raised_when_all_long_enough():
    canon = ref.canonical(ref.LIBERO_10)
    h = min(len(e["actions"]) for e in canon.values())  # exactly the shortest: allowed
    frames = _frames(ref.LIBERO_10, h, short="error")
    assert len(frames) == sum(len(e["actions"]) for e in canon.values())
