"""Per-dataset standardisers: RLDS episodes (LeRobot datasets: their RLDS copy, `lerobot.py`) -> one canonical schema.

Canonical action convention (every dataset is converted to it; `to_dataset_actions` inverts it):

    a = [dx, dy, dz, dr1, dr2, dr3, g]          float32, shape (7,)   (every layout but metaworld)
    a = [dx, dy, dz, g]                         float32, shape (4,)   (metaworld: no rotation)

The gripper is always the last dim (`gripper_dims`); a layout's `action_dim` says how many there are.

* `dx..dz`: commanded end-effector translation delta, in the dataset's native units.
* `dr1..dr3`: commanded end-effector rotation delta in the dataset's native small-angle
  parameterisation (Bridge: roll/pitch/yaw deltas; LIBERO: axis-angle OSC deltas). For the small
  per-step rotations of these datasets the two agree to first order; normalisation statistics are
  per dataset, so the scales need not match.
* `g`: gripper command, **absolute, in [0, 1], 1 = open, 0 = closed** (the Octo/OpenVLA convention).
  Bridge stores this already (but continuous at transitions: it is binarised, see below); LIBERO
  stores -1 = open / +1 = close and is mapped linearly. MetaWorld's 4th action dim is the grab
  effort, -1 = open / +1 = close (its scripted experts send exactly -1 or +1 in most tasks, 0 or
  0.6-0.8 in a few): mapped linearly like LIBERO's, so g = (1 - effort) / 2.

Dataset quirks handled here:
* Bridge's last step is an all-zero null action (its gripper 0 would read as "close"): dropped.
* Bridge's gripper passes through a few intermediate values at transitions: binarised like Octo /
  OpenVLA (>0.95 open, <0.05 closed, in-between values take the state reached next).
* Bridge pads missing views with all-zero JPEGs and its `has_image_*` flags are always False, so the
  flags are ignored; dummy views are detected after decoding (`image_masks` False when all-zero).
* LIBERO stores both views rotated by 180 degrees. They are kept as stored (as openpi and OpenVLA do),
  so a simulator feeding a trained policy must rotate its renders the same way.

The canonical episode (one tf.data element) is:

    dataset      string []         builder name (e.g. 'bridge_dataset', 'liber_o10')
    episode_id   string []         '<tfrecord file>__<index>' (unique; names the record in errors)
    file_index, record_index  int  the same id as integers (index into the source's files; record)
    step         int32  [T]
    language     string [T]
    state        float32[T, S]     S is per dataset (Bridge 7, LIBERO 8); pipelines pad to one S
    actions      float32[T, A]     canonical, unnormalised (A = the layout's action_dim: 7, MetaWorld 4)
    images       {camera: string [T]}  JPEG bytes ('' for a camera the dataset lacks)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import jax.numpy as jnp
import numpy as np

from mint_jax.errors import ConfigError, DataError

ACTION_DIM = 7  # the canonical action of every layout but metaworld
GRIPPER_DIMS = (6,)  # binary dims of the 7-D canonical action: never normalised


def gripper_dims(action_dim: int) -> tuple[int, ...]:
    """The binary (never normalised) dims of a canonical action of `action_dim` dims: the last one."""
    return (action_dim - 1,)


ERROR_MARKER = "MINT_DATA_ERROR"


@dataclasses.dataclass(frozen=True)
class Gripper:
    """Linear map between a dataset's raw gripper values and canonical g in [0, 1] (1 = open)."""

    open: float = 1.0
    closed: float = 0.0

    def to_canonical(self, raw, xp=np):
        """Works with numpy, jax.numpy and tensorflow as `xp`."""
        return xp.minimum(xp.maximum((raw - self.closed) / (self.open - self.closed), 0.0), 1.0)

    def from_canonical(self, g):
        return self.closed + g * (self.open - self.closed)


@dataclasses.dataclass(frozen=True)
class Layout:
    """How one RLDS dataset maps onto the canonical schema. Keys are '/'-paths inside `steps`."""

    name: str
    action_key: str = "action"
    state_key: str = "observation/state"
    cameras: Mapping[str, str] = dataclasses.field(default_factory=dict)  # canonical -> key
    language_key: str | None = "language_instruction"
    gripper: Gripper = Gripper()
    binarize_gripper: bool = False
    drop_last_step: bool = False
    detect: Callable | None = None  # features -> bool, for layout='auto'
    action_dim: int = ACTION_DIM  # the last dim is the gripper
    action_names: str = "[dxyz(3), drot(3), gripper in [0,1] 1=open]"  # for errors and statistics files

    def required_keys(self) -> list[str]:
        keys = [self.action_key, self.state_key, *self.cameras.values()]
        return keys + ([self.language_key] if self.language_key else [])


def _has(features, path: str) -> bool:
    try:
        _get_feature(features, path)
        return True
    except KeyError:
        return False


def _get_feature(features, path: str):
    node = features
    for part in path.split("/"):
        node = node[part]  # FeaturesDict raises KeyError on a missing key
    return node


def _is_bridge(step_features, top_features) -> bool:
    meta = top_features["episode_metadata"] if "episode_metadata" in top_features else {}
    return _has(step_features, "observation/image_0") and "has_image_0" in meta


def _is_libero(step_features, top_features) -> bool:
    return (
        _has(step_features, "observation/image")
        and _has(step_features, "observation/wrist_image")
        and tuple(_get_feature(step_features, "observation/state").shape) == (8,)
    )


BRIDGE = Layout(
    name="bridge",
    cameras={
        "primary": "observation/image_0",
        "secondary": "observation/image_1",
        "tertiary": "observation/image_2",
        "wrist": "observation/image_3",
    },
    gripper=Gripper(open=1.0, closed=0.0),
    binarize_gripper=True,
    drop_last_step=True,
    detect=_is_bridge,
)

LIBERO = Layout(
    name="libero",
    cameras={"primary": "observation/image", "wrist": "observation/wrist_image"},
    gripper=Gripper(open=-1.0, closed=1.0),
    detect=_is_libero,
)


def _is_lerobot_libero_openpi(step_features, top_features) -> bool:
    return (
        _has(step_features, "image")
        and _has(step_features, "wrist_image")
        and tuple(_get_feature(step_features, "state").shape) == (8,)
        and tuple(_get_feature(step_features, "actions").shape) == (7,)
    )


def _is_lerobot_libero(step_features, top_features) -> bool:
    return (
        _has(step_features, "observation/images/image")
        and _has(step_features, "observation/images/image2")
        and tuple(_get_feature(step_features, "observation/state").shape) == (8,)
        and tuple(_get_feature(step_features, "action").shape) == (7,)
    )


# LIBERO as LeRobot datasets, read through their RLDS copy (`lerobot.py`: feature names with '.' -> '/'). Both hold
# the same demonstrations as the `libero_*_no_noops` RLDS (LIBERO-Spatial/Object/Goal/10: 1693 episodes, 40 tasks),
# so LIBERO's conventions hold: gripper -1 open / +1 close, views kept as stored (rotated 180 degrees), state 8-D
# [EEF pos (3), axis-angle (3), gripper qpos (2)].
# * openpi's `physical-intelligence/libero` (openpi examples/libero/convert_libero_data_to_lerobot.py): features
#   `image`, `wrist_image` (dtype image, 256x256x3), `state` (8), `actions` (7), copied from the RLDS steps; fps 10.
# * LeRobot's `HuggingFaceVLA/libero` (PNG frames in the parquet) and `lerobot/libero` (mp4), v3.0 (LeRobot
#   docs/source/libero.mdx; its LiberoEnv maps agentview_image -> image, robot0_eye_in_hand_image -> image2):
#   `observation.images.image` (main view), `observation.images.image2` (wrist), `observation.state` (8), `action` (7).
LEROBOT_LIBERO_OPENPI = Layout(
    name="lerobot_libero_openpi",
    action_key="actions",
    state_key="state",
    cameras={"primary": "image", "wrist": "wrist_image"},
    gripper=Gripper(open=-1.0, closed=1.0),
    detect=_is_lerobot_libero_openpi,
)
LEROBOT_LIBERO = Layout(
    name="lerobot_libero",
    cameras={"primary": "observation/images/image", "wrist": "observation/images/image2"},
    gripper=Gripper(open=-1.0, closed=1.0),
    detect=_is_lerobot_libero,
)


def _is_sim(step_features, top_features, with_images: bool) -> bool:
    return "phase" in step_features and _has(step_features, "observation/image") == with_images


# demonstrations written by `mint sim demos` (mint_jax/sim/demos.py): canonical actions, 16-D state,
# a per-step `phase` label, with or without rendered cameras
SIM = Layout(name="mint_sim", detect=lambda s, t: _is_sim(s, t, False))
SIM_RGB = Layout(
    name="mint_sim_rgb",
    cameras={"primary": "observation/image", "wrist": "observation/wrist_image"},
    detect=lambda s, t: _is_sim(s, t, True),
)


def _is_metaworld(step_features, top_features, with_images: bool) -> bool:
    return (
        tuple(_get_feature(step_features, "action").shape) == (4,)
        and tuple(_get_feature(step_features, "observation/state").shape) == (39,)
        and _has(step_features, "observation/image") == with_images
    )


# MetaWorld demonstrations (`mint sim demos --env metaworld`, mint_jax/sim/metaworld.py): the 39-D observation
# as the state, the 4-D action [dx, dy, dz, grab effort -1 = open / +1 = close], optionally the corner camera
_METAWORLD = dict(
    action_dim=4, gripper=Gripper(open=-1.0, closed=1.0), action_names="[dxyz(3), gripper in [0,1] 1=open]"
)
METAWORLD = Layout(name="metaworld", detect=lambda s, t: _is_metaworld(s, t, False), **_METAWORLD)
METAWORLD_RGB = Layout(
    name="metaworld_rgb",
    cameras={"primary": "observation/image"},
    detect=lambda s, t: _is_metaworld(s, t, True),
    **_METAWORLD,
)

LAYOUTS: dict[str, Layout] = {
    "bridge": BRIDGE,
    "libero": LIBERO,
    "mint_sim": SIM,
    "mint_sim_rgb": SIM_RGB,
    "metaworld": METAWORLD,
    "metaworld_rgb": METAWORLD_RGB,
    "lerobot_libero": LEROBOT_LIBERO,
    "lerobot_libero_openpi": LEROBOT_LIBERO_OPENPI,
}


def generic_layout(
    keys: Mapping[str, str],
    *,
    gripper_open: float = 1.0,
    gripper_closed: float = 0.0,
    binarize_gripper: bool = False,
    drop_last_step: bool = False,
) -> Layout:
    """A layout for any RLDS dataset, from a key mapping.

    `keys`: `action`, `state` (paths inside `steps`, '/'-separated), `language` (optional) and
    `image.<camera>` for each camera, e.g.
    `{"action": "action", "state": "observation/state", "image.primary": "observation/rgb"}`.
    """
    known = {"action", "state", "language"}
    bad = [k for k in keys if k not in known and not k.startswith("image.")]
    if bad:
        raise ConfigError(f"generic layout: unknown key(s) {bad}; use action, state, language, image.<camera>")
    for k in ("action", "state"):
        if k not in keys:
            raise ConfigError(f"generic layout: the key mapping needs '{k}' (got {dict(keys)})")
    cams = {k.split(".", 1)[1]: v for k, v in keys.items() if k.startswith("image.")}
    return Layout(
        name="generic",
        action_key=keys["action"],
        state_key=keys["state"],
        cameras=cams,
        language_key=keys.get("language"),
        binarize_gripper=binarize_gripper,
        gripper=Gripper(open=gripper_open, closed=gripper_closed),
        drop_last_step=drop_last_step,
    )


def get_layout(name: str, source=None, *, keys: Mapping[str, str] | None = None, **generic_kw) -> Layout:
    """Look up a layout by name; 'auto' detects one of `LAYOUTS` (bridge, libero, LeRobot's LIBERO, ...) from the
    dataset's features."""
    if name == "generic":
        if not keys:
            raise ConfigError(
                "layout 'generic' needs a key mapping (e.g. --keys action=action "
                "state=observation/state image.primary=observation/image)"
            )
        return generic_layout(keys, **generic_kw)
    if name == "auto":
        if source is None:
            raise ConfigError("layout 'auto' needs an opened dataset to inspect")
        for layout in LAYOUTS.values():
            try:
                if layout.detect(source.step_features, source.features):
                    return layout
            except (KeyError, TypeError):
                continue
        raise DataError(
            f"unknown layout: the features match none of {sorted(LAYOUTS)} (step features: "
            f"{sorted(source.step_features.keys())}); pass --layout generic with --keys",
            path=str(source.directory / "features.json"),
        )
    if name not in LAYOUTS:
        raise ConfigError(f"unknown layout '{name}' (known: auto, generic, {', '.join(sorted(LAYOUTS))})")
    return LAYOUTS[name]


def validate_layout(layout: Layout, source) -> int:
    """Check that the dataset has every key the layout reads, with the layout's action size. Returns state dim."""
    where = str(source.directory / "features.json")
    for key in layout.required_keys():
        if not _has(source.step_features, key):
            raise DataError(
                f"missing feature for layout '{layout.name}' (steps has {sorted(source.step_features.keys())})",
                path=where,
                key=f"steps/{key}",
            )
    action_shape = tuple(_get_feature(source.step_features, layout.action_key).shape)
    if action_shape != (layout.action_dim,):
        raise DataError(
            f"action has shape {action_shape}, expected ({layout.action_dim},) = {layout.action_names} "
            f"(layout '{layout.name}')",
            path=where,
            key=f"steps/{layout.action_key}",
        )
    state_shape = tuple(_get_feature(source.step_features, layout.state_key).shape)
    if len(state_shape) != 1:
        raise DataError(f"state must be a vector, got shape {state_shape}", path=where, key=f"steps/{layout.state_key}")
    return state_shape[0]


# ---------------------------------------------------------------------------- TF (graph) side


def _binarize_tf(g, tf):
    """Octo/OpenVLA binarisation: >0.95 -> 1, <0.05 -> 0, in-between takes the next definite value
    (or, at the very end, the last definite one; 0.5-threshold when no value is definite)."""
    definite = (g > 0.95) | (g < 0.05)
    value = tf.cast(g > 0.5, tf.float32)
    pos = tf.cast(tf.where(definite)[:, 0], tf.int32)  # indices of definite values
    n = tf.shape(pos)[0]
    before = tf.cumsum(tf.cast(definite, tf.int32), exclusive=True)  # definite values before t
    nxt = tf.gather(pos, tf.minimum(before, tf.maximum(n - 1, 0)))
    filled = tf.gather(value, nxt)
    return tf.where(definite | (n == 0), value, filled)


def used_cameras(layout: Layout, with_images: bool, cameras=None) -> dict:
    """Canonical camera -> key for the cameras a pipeline uses (all of the layout's if None)."""
    if not with_images:
        return {}
    return {c: k for c, k in layout.cameras.items() if cameras is None or c in cameras}


def read_keys(layout: Layout, with_images: bool, cameras=None) -> list[str]:
    """The `steps` keys a pipeline must parse for `layout` (unused cameras are never copied)."""
    keys = [layout.action_key, layout.state_key] + ([layout.language_key] if layout.language_key else [])
    return keys + list(used_cameras(layout, with_images, cameras).values())


def make_standardize_fn(layout: Layout, dataset_name: str, *, with_images: bool = True, cameras=None):
    """A tf.data map function: episode from `rlds.read_episodes` -> canonical episode."""
    from mint_jax.data._tf import tf

    gripper = layout.gripper

    def fn(episode):
        steps, eid = episode["steps"], episode["episode_id"]
        raw = tf.cast(steps[layout.action_key], tf.float32)
        state = tf.cast(steps[layout.state_key], tf.float32)
        t = tf.shape(raw)[0]
        checks = [
            tf.debugging.Assert(
                tf.reduce_all(tf.math.is_finite(raw)),
                [ERROR_MARKER, eid, f"non-finite (NaN/inf) value in steps/{layout.action_key}"],
            ),
            tf.debugging.Assert(
                tf.shape(state)[0] == t,
                [
                    ERROR_MARKER,
                    eid,
                    f"steps/{layout.state_key} and steps/{layout.action_key} "
                    "have different numbers of steps (missing key in the record?)",
                ],
            ),
        ]
        with tf.control_dependencies(checks):
            g = gripper.to_canonical(raw[:, -1], xp=tf)
        if layout.binarize_gripper:
            g = _binarize_tf(g, tf)
        out = {
            "language": steps[layout.language_key] if layout.language_key else tf.fill([t], ""),
            "state": state,
            "actions": tf.concat([raw[:, :-1], g[:, None]], axis=-1),
        }
        if with_images:
            out["images"] = {c: steps[k] for c, k in used_cameras(layout, True, cameras).items()}
        if layout.drop_last_step:
            t = tf.maximum(t - 1, 0)
            out = tf.nest.map_structure(lambda x: x[:t], out)
        out["step"] = tf.range(t, dtype=tf.int32)
        out["dataset"] = tf.constant(dataset_name)
        out["episode_id"] = eid
        for k in ("file_index", "record_index"):  # integer ids, for pipelines that carry ids per frame
            if k in episode:
                out[k] = episode[k]
        if "metadata" in episode:  # episode-level strings (e.g. the file path an episode filter reads)
            out["metadata"] = episode["metadata"]
        return out

    return fn


# ---------------------------------------------------------------------------- inverse (numpy/jax)


def to_dataset_actions(actions, layout: Layout):
    """Canonical actions (..., A) -> the dataset's raw convention, for evaluation and serving.

    Works on numpy and jax arrays. Binarisation and the dropped Bridge null step are not undone.
    """
    if actions.shape[-1] != layout.action_dim:
        raise ValueError(f"actions have {actions.shape[-1]} dims, layout '{layout.name}' has {layout.action_dim}")
    g = layout.gripper.from_canonical(actions[..., -1:])
    if hasattr(actions, "at"):  # jax array
        return jnp.concatenate([actions[..., :-1], g], axis=-1)
    return np.concatenate([actions[..., :-1], g], axis=-1)
