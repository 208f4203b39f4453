"""An independent reading of the RLDS fixtures, for tests to check mint_jax against.

Nothing here uses mint_jax's readers or standardisers: raw episodes come straight from TFDS
(`builder_from_directory(...).as_dataset(..., decoders={"steps": SkipDecoding()})`, with TFDS's own
`tfds_id`, which is the `episode_id` format mint_jax promises), and the canonical conventions are
re-implemented from their documentation (`shared/fixtures/rlds/README.md`, `standardize.py` docstring):

* Bridge: drop the last (all-zero null) step; gripper binarised like Octo's
  `binarize_gripper_actions` (a reverse scan, ported to numpy below); cameras image_0..image_3 ->
  primary/secondary/tertiary/wrist.
* LIBERO: gripper -1 = open / +1 = close -> 1 / 0; no step dropped; cameras image / wrist_image.
"""

from __future__ import annotations

import functools

import numpy as np
import tensorflow as tf  # noqa: E402
import tensorflow_datasets as tfds  # noqa: E402

import mint_jax.data  # noqa: F401  (hides GPUs from TensorFlow before it initialises)
from tests.fixtures import rlds_path

BRIDGE = "bridge_dataset"
LIBERO_10 = "libero_10_no_noops"
LIBERO_SPATIAL = "libero_spatial_no_noops"
LIBEROS = (LIBERO_10, LIBERO_SPATIAL)
BUILDER_NAMES = {BRIDGE: "bridge_dataset", LIBERO_10: "liber_o10", LIBERO_SPATIAL: "libero_spatial"}
CAMERAS = {
    BRIDGE: {"primary": "image_0", "secondary": "image_1", "tertiary": "image_2", "wrist": "image_3"},
    LIBERO_10: {"primary": "image", "wrist": "wrist_image"},
    LIBERO_SPATIAL: {"primary": "image", "wrist": "wrist_image"},
}


def octo_binarize(g: np.ndarray) -> np.ndarray:
    """numpy port of Octo's `binarize_gripper_actions` (also OpenVLA's): a reverse scan.

    new = empty_like(g); carry = g[-1]
    for i in reversed(range(len(g))): carry = carry if in_between[i] else float(open[i]); new[i] = carry
    """
    g = np.asarray(g, np.float32)
    open_mask, closed_mask = g > 0.95, g < 0.05
    in_between = ~(open_mask | closed_mask)
    out = np.empty_like(g)
    carry = g[-1]
    for i in reversed(range(len(g))):
        if not in_between[i]:
            carry = np.float32(open_mask[i])
        out[i] = carry
    return out


@functools.cache
def raw_episodes(name: str, split: str = "train") -> tuple[dict, ...]:
    """Raw episodes in TFDS file order: dicts of numpy arrays, images still JPEG bytes."""
    builder = tfds.builder_from_directory(str(rlds_path(name) / "1.0.0"))
    ds = builder.as_dataset(
        split=split,
        shuffle_files=False,
        decoders={"steps": tfds.decode.SkipDecoding()},
        read_config=tfds.ReadConfig(add_tfds_id=True),
    )
    out = []
    for ep in ds.as_numpy_iterator():
        steps, obs = ep["steps"], ep["steps"]["observation"]
        out.append(
            {
                "episode_id": ep["tfds_id"],
                "action": np.asarray(steps["action"], np.float32),
                "state": np.asarray(obs["state"], np.float32),
                "language": list(steps["language_instruction"]),
                "images": {k: list(obs[k]) for k in CAMERAS[name].values()},
                "metadata": {k: v for k, v in ep.get("episode_metadata", {}).items()},
            }
        )
    return tuple(out)


def canonical_reference(name: str, raw: dict) -> dict:
    """The canonical episode implied by the documented conventions, computed from `raw`."""
    a = raw["action"]
    if name == BRIDGE:
        keep = len(a) - 1  # the last step is an all-zero null action
        g = octo_binarize(a[:, 6])[:keep]
        actions = np.concatenate([a[:keep, :6], g[:, None]], axis=1)
    else:
        keep = len(a)
        actions = np.concatenate([a[:, :6], ((1.0 - a[:, 6]) / 2.0)[:, None]], axis=1)  # -1 open -> 1
    return {
        "episode_id": raw["episode_id"],
        "dataset": BUILDER_NAMES[name].encode(),
        "actions": actions.astype(np.float32),
        "state": raw["state"][:keep],
        "language": raw["language"][:keep],
        "step": np.arange(keep, dtype=np.int32),
        "images": {cam: raw["images"][key][:keep] for cam, key in CAMERAS[name].items()},
    }


@functools.cache
def canonical(name: str, split: str = "train") -> dict:
    """{episode_id (bytes): canonical reference episode}."""
    return {r["episode_id"]: canonical_reference(name, r) for r in raw_episodes(name, split)}


def all_frames(names, split: str = "train"):
    """(state [N, S], actions [N, 7]) over every canonical frame of the datasets `names`."""
    eps = [e for n in names for e in canonical(n, split).values()]
    return (np.concatenate([e["state"] for e in eps]), np.concatenate([e["actions"] for e in eps]))


def chunk_reference(actions: np.ndarray, t: int, horizon: int, pad_mode: str):
    """(chunk [H, 7], is_pad [H]) from step t, built from the chunking docstring."""
    T = len(actions)
    chunk = np.zeros((horizon, actions.shape[1]), np.float32)
    is_pad = np.zeros(horizon, bool)
    for i in range(horizon):
        if t + i < T:
            chunk[i] = actions[t + i]
            continue
        is_pad[i] = True
        if pad_mode == "repeat":
            chunk[i] = actions[T - 1]
        elif pad_mode == "hold":
            chunk[i, 6] = actions[T - 1, 6]  # zero motion, gripper held
        elif pad_mode != "zero":
            raise ValueError(pad_mode)
    return chunk, is_pad


def decode(jpeg: bytes) -> np.ndarray:
    return tf.io.decode_jpeg(jpeg, channels=3).numpy()


def frames_of(batches) -> dict:
    """{(dataset, episode_id, step): per-frame dict} from loader batches; asserts no duplicates."""
    out = {}
    for b in batches:
        for j in range(len(b["step"])):
            key = (b["dataset"][j], b["episode_id"][j], int(b["step"][j]))
            assert key not in out, f"frame {key} seen twice"
            out[key] = {k: ({c: v[j] for c, v in b[k].items()} if isinstance(b[k], dict) else b[k][j]) for k in b}
    return out
