"""Per-dataset conventions (Bridge, LIBERO) on the fixtures, against an independent raw read.

The expected values come from `tests/rlds_reference.py` (TFDS + numpy, no mint_jax reader); the
values under test come from mint_jax's `open_dataset` / `canonical_episodes` / `Loader`.
"""

from __future__ import annotations

import dataclasses
import functools
import json

import jax.numpy as jnp
import numpy as np
import pytest

from mint_jax.data import DataConfig, DatasetSpec, Loader, standardize
from mint_jax.data.dataset import canonical_episodes, iterate_numpy, open_dataset
from mint_jax.data.standardize import generic_layout, get_layout, to_dataset_actions
from mint_jax.errors import ConfigError
from tests import rlds_reference as ref
from tests.fixtures import rlds_path

SPLITS = [(ref.BRIDGE, "train"), (ref.BRIDGE, "val"), (ref.LIBERO_10, "train"), (ref.LIBERO_SPATIAL, "train")]
LIBERO_KEYS = {
    "action": "action",
    "state": "observation/state",
    "image.primary": "observation/image",
    "image.wrist": "observation/wrist_image",
    "language": "language_instruction",
}


def _mint_episodes(spec: DatasetSpec, with_images: bool = True) -> dict:
    d = open_dataset(spec)
    eps = iterate_numpy(canonical_episodes(d, with_images=with_images), d.source.files)
    return {e["episode_id"]: e for e in eps}


@functools.cache
def mint_canonical(name: str, split: str = "train") -> dict:
    return _mint_episodes(DatasetSpec(str(rlds_path(name)), split=split))


@pytest.fixture(scope="module", params=SPLITS, ids=[f"{n}-{s}" for n, s in SPLITS])
def pair(request):
    """(name, split, {id: reference episode}, {id: mint episode})."""
    name, split = request.param
    return name, split, ref.canonical(name, split), mint_canonical(name, split)


def test_same_episodes_and_lengths(pair):
    name, split, expected, got = pair
    assert len(expected) == len(ref.raw_episodes(name, split)) > 0
    assert sorted(got) == sorted(expected), "episode ids must be TFDS's tfds_id (<file>__<index>)"
    for eid, e in expected.items():
        g = got[eid]
        assert g["dataset"] == ref.BUILDER_NAMES[name].encode()
        assert g["actions"].shape == e["actions"].shape and g["actions"].dtype == np.float32
        np.testing.assert_array_equal(g["step"], np.arange(len(e["actions"])))


def test_actions_state_language_images(pair):
    """Every canonical field equals the one implied by the raw record and the documented layout."""
    name, split, expected, got = pair
    for eid, e in expected.items():
        g = got[eid]
        np.testing.assert_array_equal(g["actions"], e["actions"], err_msg=str(eid))
        np.testing.assert_array_equal(g["state"], e["state"], err_msg=str(eid))
        assert list(g["language"]) == e["language"]
        assert set(g["images"]) == set(ref.CAMERAS[name])
        for cam in ref.CAMERAS[name]:
            assert list(g["images"][cam]) == e["images"][cam], f"{eid} camera {cam}"


# ------------------------------------------------------------------------------------ Bridge


@pytest.mark.parametrize("split", ["train", "val"])
def test_bridge_last_null_step_dropped(split):
    raws = ref.raw_episodes(ref.BRIDGE, split)
    got = mint_canonical(ref.BRIDGE, split)
    for raw in raws:
        assert np.all(raw["action"][-1] == 0.0), "fixture: Bridge's last step is an all-zero null action"
        g = got[raw["episode_id"]]
        assert len(g["actions"]) == len(raw["action"]) - 1
        assert len(g["state"]) == len(g["language"]) == len(g["step"]) == len(raw["action"]) - 1
        # The last canonical step is the raw second-to-last one, not the null action.
        np.testing.assert_array_equal(g["actions"][-1, :6], raw["action"][-2, :6])
        np.testing.assert_array_equal(g["state"][-1], raw["state"][-2])
        assert np.any(g["actions"][-1] != 0.0)


@pytest.mark.parametrize("split", ["train", "val"])
def test_bridge_gripper_binarised_like_octo(split):
    n_in_between = 0
    for raw in ref.raw_episodes(ref.BRIDGE, split):
        g_raw = raw["action"][:, 6]
        in_between = (g_raw > 0.05) & (g_raw < 0.95)
        n_in_between += int(in_between.sum())
        g = mint_canonical(ref.BRIDGE, split)[raw["episode_id"]]["actions"][:, 6]
        assert set(np.unique(g).tolist()) <= {0.0, 1.0}, "canonical gripper must be binary"
        np.testing.assert_array_equal(g, ref.octo_binarize(g_raw)[:-1])
        # 1 = open: away from transitions the binarised value is the raw (already 1=open) value.
        definite = ~in_between[:-1]
        np.testing.assert_array_equal(g[definite], np.round(g_raw[:-1][definite]))
    assert n_in_between > 0, "fixture should contain in-between gripper values to binarise"


def test_bridge_first_six_dims_unchanged():
    for raw in ref.raw_episodes(ref.BRIDGE, "train"):
        g = mint_canonical(ref.BRIDGE)[raw["episode_id"]]
        np.testing.assert_array_equal(g["actions"][:, :6], raw["action"][:-1, :6])


def test_bridge_camera_mapping():
    for raw in ref.raw_episodes(ref.BRIDGE, "train"):
        g = mint_canonical(ref.BRIDGE)[raw["episode_id"]]
        for cam, key in [
            ("primary", "image_0"),
            ("secondary", "image_1"),
            ("tertiary", "image_2"),
            ("wrist", "image_3"),
        ]:
            assert list(g["images"][cam]) == raw["images"][key][:-1]


def test_bridge_language_and_unlabeled_episode():
    unlabeled = 0
    for split in ("train", "val"):
        for raw in ref.raw_episodes(ref.BRIDGE, split):
            lang = list(mint_canonical(ref.BRIDGE, split)[raw["episode_id"]]["language"])
            assert lang == raw["language"][:-1]
            if not raw["metadata"]["has_language"]:
                unlabeled += 1
                assert lang == [b""] * (len(raw["action"]) - 1)
            else:
                assert all(s for s in lang), "labelled episodes have an instruction on every step"
    assert unlabeled == 1, "the fixture has exactly one unlabeled Bridge episode"


# ------------------------------------------------------------------------------------ LIBERO


@pytest.mark.parametrize("name", ref.LIBEROS)
def test_libero_gripper_mapping(name):
    seen = set()
    for raw in ref.raw_episodes(name):
        g_raw = raw["action"][:, 6]
        assert set(np.unique(g_raw).tolist()) == {-1.0, 1.0}
        g = mint_canonical(name)[raw["episode_id"]]["actions"]
        np.testing.assert_array_equal(g[g_raw == -1.0, 6], 1.0)  # -1 = open -> 1
        np.testing.assert_array_equal(g[g_raw == 1.0, 6], 0.0)  # +1 = close -> 0
        np.testing.assert_array_equal(g[:, :6], raw["action"][:, :6])
        assert len(g) == len(raw["action"]), "LIBERO keeps every step"
        seen |= set(np.unique(g[:, 6]).tolist())
    assert seen == {0.0, 1.0}


@pytest.mark.parametrize("name", ref.LIBEROS)
def test_libero_state_and_cameras(name):
    d = open_dataset(str(rlds_path(name)))
    assert d.state_dim == 8
    for raw in ref.raw_episodes(name):
        g = mint_canonical(name)[raw["episode_id"]]
        assert g["state"].shape == (len(raw["action"]), 8)
        np.testing.assert_array_equal(g["state"], raw["state"])
        assert set(g["images"]) == {"primary", "wrist"}
        assert list(g["images"]["primary"]) == raw["images"]["image"]
        assert list(g["images"]["wrist"]) == raw["images"]["wrist_image"]
        assert list(g["language"]) == raw["language"]


@pytest.mark.parametrize(
    "name,layout", [(ref.BRIDGE, "bridge"), (ref.LIBERO_10, "libero"), (ref.LIBERO_SPATIAL, "libero")]
)
def test_layout_auto_detection(name, layout):
    d = open_dataset(DatasetSpec(str(rlds_path(name)), layout="auto"))
    assert d.layout is standardize.LAYOUTS[layout]
    assert get_layout("auto", d.source).name == layout


@pytest.mark.parametrize("name", ref.LIBEROS)
def test_libero_builder_name_differs_from_directory(name):
    info = json.loads((rlds_path(name) / "1.0.0" / "dataset_info.json").read_text())
    builder = ref.BUILDER_NAMES[name]
    assert info["name"] == builder != name
    d = open_dataset(str(rlds_path(name)))
    assert d.name == builder
    assert len(d.source.files) == 2
    assert all(f.split("/")[-1].startswith(f"{builder}-train.tfrecord-") for f in d.source.files)
    for eid, ep in mint_canonical(name).items():
        assert ep["dataset"] == builder.encode()
        assert eid.startswith(f"{builder}-train.tfrecord-".encode())


@pytest.mark.parametrize("name", [ref.BRIDGE, *ref.LIBEROS])
def test_dataset_folder_and_version_folder_both_open(name):
    top, version = rlds_path(name), rlds_path(name) / "1.0.0"
    a, b = open_dataset(str(top)), open_dataset(str(version))
    assert a.source.directory == b.source.directory == version
    assert a.source.files == b.source.files
    assert a.source.num_episodes == b.source.num_episodes == len(ref.raw_episodes(name))
    assert a.layout == b.layout and a.state_dim == b.state_dim
    ids_b = sorted(_mint_episodes(DatasetSpec(str(version)), with_images=False))
    assert ids_b == sorted(mint_canonical(name))


# ------------------------------------------------------------------------- inverse transform


@pytest.mark.parametrize("name", ref.LIBEROS)
def test_to_dataset_actions_inverts_libero_numpy(name):
    for raw in ref.raw_episodes(name):
        canon = mint_canonical(name)[raw["episode_id"]]["actions"]
        back = to_dataset_actions(canon, standardize.LIBERO)
        assert isinstance(back, np.ndarray) and back.dtype == np.float32
        np.testing.assert_array_equal(back, raw["action"])
        # Batched chunks [N, H, 7] work too.
        chunks = np.stack([canon[:4], canon[-4:]])
        np.testing.assert_array_equal(
            to_dataset_actions(chunks, standardize.LIBERO), np.stack([raw["action"][:4], raw["action"][-4:]])
        )


@pytest.mark.parametrize("name", ref.LIBEROS)
def test_to_dataset_actions_inverts_libero_jax(name):
    raws = ref.raw_episodes(name)
    canon = jnp.asarray(np.concatenate([mint_canonical(name)[r["episode_id"]]["actions"] for r in raws]))
    back = to_dataset_actions(canon, standardize.LIBERO)
    assert isinstance(back, type(canon)) and back.dtype == jnp.float32
    np.testing.assert_array_equal(np.asarray(back), np.concatenate([r["action"] for r in raws]))
    chunks = to_dataset_actions(canon[:12].reshape(3, 4, 7), standardize.LIBERO)  # [N, H, 7]
    np.testing.assert_array_equal(np.asarray(chunks), raws[0]["action"][:12].reshape(3, 4, 7))


def test_to_dataset_actions_bridge_and_bad_shape():
    raw = ref.raw_episodes(ref.BRIDGE)[0]
    canon = mint_canonical(ref.BRIDGE)[raw["episode_id"]]["actions"]
    back = to_dataset_actions(canon, standardize.BRIDGE)  # gripper already 1 = open in [0, 1]
    np.testing.assert_array_equal(back, canon)
    np.testing.assert_array_equal(back[:, :6], raw["action"][:-1, :6])
    with pytest.raises(ValueError, match="6 dims"):
        to_dataset_actions(np.zeros((3, 6), np.float32), standardize.LIBERO)


# ------------------------------------------------------------------------------ dummy cameras


@pytest.fixture(scope="module")
def bridge_image_frames():
    cfg = DataConfig(
        datasets=(DatasetSpec(str(rlds_path(ref.BRIDGE))),),
        horizon=2,
        batch_size=32,
        normalization="none",
        actions_only=False,
        shuffle=False,
        repeat=False,
        cameras=("primary", "secondary", "tertiary", "wrist"),
        image_size=(256, 256),
    )
    return ref.frames_of(Loader(cfg, process_index=0, process_count=1))


def test_bridge_dummy_views_masked(bridge_image_frames):
    frames = bridge_image_frames
    expected = ref.canonical(ref.BRIDGE)
    assert len(frames) == sum(len(e["actions"]) for e in expected.values())
    counts = {True: 0, False: 0}
    decoded = {}
    for (_, eid, t), f in frames.items():
        for cam in ("primary", "secondary", "tertiary", "wrist"):
            jpeg = expected[eid]["images"][cam][t]
            if jpeg not in decoded:
                decoded[jpeg] = ref.decode(jpeg)
            pixels = decoded[jpeg]
            real = bool(pixels.max() > 0)
            assert bool(f["image_masks"][cam]) == real, f"{eid} step {t} camera {cam}"
            assert f["images"][cam].dtype == np.uint8
            np.testing.assert_array_equal(f["images"][cam], pixels)
            counts[real] += 1
    assert counts[True] > 0 and counts[False] > 0, "fixture has both real and all-zero views"


def test_bridge_has_image_flags_ignored(bridge_image_frames):
    """All `has_image_*` flags are False in the fixture, yet image_0 frames are masked True."""
    raws = ref.raw_episodes(ref.BRIDGE)
    assert not any(r["metadata"][f"has_image_{i}"] for r in raws for i in range(4))
    assert all(f["image_masks"]["primary"] for f in bridge_image_frames.values())


def test_libero_missing_camera_is_zeros_and_masked():
    # Mixed with Bridge (which has a 'secondary' view), LIBERO frames get zeros + mask False there.
    cfg = DataConfig(
        datasets=(DatasetSpec(str(rlds_path(ref.LIBERO_SPATIAL))), DatasetSpec(str(rlds_path(ref.BRIDGE)))),
        horizon=2,
        state_dim=8,
        batch_size=64,
        normalization="none",
        actions_only=False,
        shuffle=False,
        repeat=False,
        cameras=("primary", "secondary", "wrist"),
        image_size=(64, 64),
    )
    frames = ref.frames_of(Loader(cfg, process_index=0, process_count=1))
    libero = {k: f for k, f in frames.items() if f["dataset"] == b"libero_spatial"}
    assert len(libero) == sum(len(e["actions"]) for e in ref.canonical(ref.LIBERO_SPATIAL).values())
    assert len(frames) > len(libero)
    for f in libero.values():
        assert f["image_masks"]["primary"] and f["image_masks"]["wrist"]
        assert not f["image_masks"]["secondary"]
        assert f["images"]["secondary"].shape == (64, 64, 3) and not f["images"]["secondary"].any()
        assert f["images"]["primary"].any()
    assert any(f["image_masks"]["secondary"] for f in frames.values() if f["dataset"] == b"bridge_dataset")


def test_camera_in_no_dataset_is_an_error():
    cfg = DataConfig(
        datasets=(DatasetSpec(str(rlds_path(ref.LIBERO_SPATIAL))),),
        cameras=("primary", "secondary"),
        normalization="none",
    )
    with pytest.raises(ConfigError, match="secondary"):
        Loader(cfg, process_index=0, process_count=1)


# ----------------------------------------------------------------------------- generic layout


def test_generic_layout_fields_match_libero():
    lay = generic_layout(LIBERO_KEYS, gripper_open=-1, gripper_closed=1)
    lib = standardize.LIBERO
    assert (
        lay.action_key,
        lay.state_key,
        dict(lay.cameras),
        lay.language_key,
        lay.gripper,
        lay.binarize_gripper,
        lay.drop_last_step,
    ) == (
        lib.action_key,
        lib.state_key,
        dict(lib.cameras),
        lib.language_key,
        lib.gripper,
        lib.binarize_gripper,
        lib.drop_last_step,
    )


def _assert_episodes_equal(a: dict, b: dict):
    assert sorted(a) == sorted(b)
    for eid in a:
        x, y = a[eid], b[eid]
        assert set(x) == set(y)
        assert x["dataset"] == y["dataset"]
        for k in ("actions", "state", "step", "language"):
            np.testing.assert_array_equal(x[k], y[k], err_msg=f"{eid} {k}")
        assert set(x["images"]) == set(y["images"])
        for cam in x["images"]:
            assert list(x["images"][cam]) == list(y["images"][cam])


def test_generic_layout_reproduces_libero_output():
    path = str(rlds_path(ref.LIBERO_10))
    libero = mint_canonical(ref.LIBERO_10)
    # (a) through DatasetSpec(layout='generic', keys=..., gripper_open/closed)
    spec = DatasetSpec(path, layout="generic", keys=LIBERO_KEYS, gripper_open=-1.0, gripper_closed=1.0)
    assert open_dataset(spec).layout.name == "generic"
    _assert_episodes_equal(_mint_episodes(spec), libero)
    # (b) standardize.generic_layout swapped into an opened dataset
    d = dataclasses.replace(open_dataset(path), layout=generic_layout(LIBERO_KEYS, gripper_open=-1, gripper_closed=1))
    eps = {e["episode_id"]: e for e in iterate_numpy(canonical_episodes(d, with_images=True), d.source.files)}
    _assert_episodes_equal(eps, libero)


def test_generic_layout_default_gripper_differs_from_libero():
    """Negative control: with the default gripper convention (1 open, 0 closed) the output differs."""
    spec = DatasetSpec(str(rlds_path(ref.LIBERO_10)), layout="generic", keys=LIBERO_KEYS)
    eps = _mint_episodes(spec, with_images=False)
    libero = mint_canonical(ref.LIBERO_10)
    with pytest.raises(AssertionError):
        for eid in libero:
            np.testing.assert_array_equal(eps[eid]["actions"][:, 6], libero[eid]["actions"][:, 6])
    for eid in libero:  # only the gripper changes
        np.testing.assert_array_equal(eps[eid]["actions"][:, :6], libero[eid]["actions"][:, :6])


# ------------------------------------------------------------------- binarisation, synthetic


def _random_gripper(rng, n_transitions=6):
    """Definite plateaus (near 1 or near 0) joined by runs of 1..4 in-between values; ends definite."""
    g, state = [], int(rng.integers(0, 2))
    for _ in range(n_transitions):
        n = int(rng.integers(1, 6))
        g += list(rng.uniform(0.96, 1.0, n) if state else rng.uniform(0.0, 0.04, n))
        state = 1 - state
        g += list(rng.uniform(0.06, 0.94, rng.integers(1, 5)))
    g += [float(state)] * int(rng.integers(1, 4))
    return np.asarray(g, np.float32)


def test_binarize_matches_octo_on_longer_transitions():
    """The fixture has one in-between value per transition; real Bridge has runs of a few."""
    from mint_jax.data._tf import tf

    rng = np.random.default_rng(0)
    for _ in range(20):
        g = _random_gripper(rng)
        got = standardize._binarize_tf(tf.constant(g), tf).numpy()
        np.testing.assert_array_equal(got, ref.octo_binarize(g), err_msg=str(g))
        assert set(np.unique(got).tolist()) <= {0.0, 1.0}
