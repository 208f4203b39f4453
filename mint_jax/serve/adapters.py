"""Observation adapters: a request's keys -> the raw observation `Policy.observation` takes, and the policy's
actions (canonical dataset units) -> the convention the client's dataset uses.

    adapter = make_adapter("libero", ObservationSpec.of(policy), resize=False)
    raw = adapter.observation(msg)           # {"images": {cam: (H, W, 3) uint8}, "state": (S,), "prompt": str}
    actions = adapter.actions_out(a_HA)      # LIBERO: gripper -1 = open, +1 = close
    demo = adapter.actions_in(chunk_HA)      # a demonstration chunk the client sent -> canonical

Layouts (`LAYOUTS`):

    libero   openpi's LIBERO client: `observation/image` (camera primary) and `observation/wrist_image` (wrist),
             uint8 (H, W, 3); `observation/state` (8,) = eef position 3 + axis-angle 3 + gripper qpos 2;
             `prompt` str. Actions leave, and demonstration chunks arrive, in the LIBERO dataset's convention
             (`data/standardize.py: LIBERO`: gripper -1 = open, +1 = close).
    generic  the project's raw observation: `images` {camera: uint8 (H, W, 3)}, optional `image_masks`
             {camera: bool}, `state` (S,), `prompt` str; actions in the canonical convention (gripper 1 = open).

Checks, each a one-line `ObservationError` naming the key: a missing or unknown key, an image that is not
uint8 (H, W, 3) or not the checkpoint's `image_size` (unless `resize`: bilinear, as the data pipeline
resizes), a state of another length than the checkpoint's statistics or with NaN/inf, a prompt that is not
a string. The state is normalised later, by the policy, from the checkpoint's statistics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from mint_jax.data.standardize import LIBERO, to_dataset_actions
from mint_jax.errors import ConfigError
from mint_jax.policy.api import Policy
from mint_jax.policy.observation import ObservationError

LAYOUTS = ("libero", "generic")


@dataclasses.dataclass(frozen=True)
class ObservationSpec:
    """What a checkpoint reads: its cameras and image size, its state length, whether it takes a prompt."""

    cameras: tuple[str, ...]
    image_size: tuple[int, int]
    state_dim: int  # 0: no state input
    state_exact: bool  # True: exactly state_dim values (the statistics' length); False: 1..state_dim
    takes_prompt: bool

    @staticmethod
    def of(policy: Policy) -> ObservationSpec:
        ctx = policy.cfg.context
        stats_dim = policy.normalizer.state_dim
        state_dim = 0 if not ctx.state_dim else (stats_dim or ctx.state_dim)
        return ObservationSpec(
            cameras=tuple(ctx.cameras) if ctx.vision != "none" else (),
            image_size=tuple(ctx.image_size),
            state_dim=state_dim,
            state_exact=bool(ctx.state_dim and stats_dim),
            takes_prompt=ctx.text != "none",
        )


def _kind(value) -> str:
    if isinstance(value, np.ndarray):
        return f"an array of dtype {value.dtype} and shape {value.shape}"
    return type(value).__name__


def _image(key: str, value, size: tuple[int, int], resize: bool) -> np.ndarray:
    h, w = size
    if not isinstance(value, np.ndarray):
        raise ObservationError(f"'{key}' must be a uint8 image array (H, W, 3), got {_kind(value)}")
    if value.ndim != 3 or value.shape[-1] != 3:
        raise ObservationError(f"'{key}' has shape {value.shape}, expected ({h}, {w}, 3) (height, width, RGB)")
    if value.dtype != np.uint8:
        raise ObservationError(f"'{key}' has dtype {value.dtype}, expected uint8 (pixels 0..255)")
    if value.shape[:2] == (h, w):
        return value
    if not resize:
        raise ObservationError(
            f"'{key}' is {value.shape[0]}x{value.shape[1]}, the checkpoint takes {h}x{w} "
            "(resize on the client, or serve with --resize)"
        )
    if min(value.shape[:2]) < 1:
        raise ObservationError(f"'{key}' has shape {value.shape}: an empty image cannot be resized")
    from PIL import Image

    return np.asarray(Image.fromarray(np.ascontiguousarray(value)).resize((w, h), Image.BILINEAR))


def _state(key: str, value, spec: ObservationSpec) -> np.ndarray:
    if isinstance(value, (list, tuple)):
        try:
            value = np.asarray(value)
        except (ValueError, TypeError):
            raise ObservationError(f"'{key}' must be a list or array of numbers") from None
    if not isinstance(value, np.ndarray) or value.dtype.kind not in "iuf":
        raise ObservationError(f"'{key}' must be a numeric array ({spec.state_dim},), got {_kind(value)}")
    n = spec.state_dim
    if value.ndim != 1 or (value.shape[0] != n if spec.state_exact else not 1 <= value.shape[0] <= n):
        want = f"({n},)" if spec.state_exact else f"(<= {n},)"
        raise ObservationError(f"'{key}' has shape {value.shape}, expected {want} (the checkpoint's state)")
    s = value.astype(np.float32)
    bad = np.flatnonzero(~np.isfinite(s))
    if bad.size:
        raise ObservationError(f"'{key}' has NaN/inf at index {bad[:4].tolist()}")
    return s


def _prompt(key: str, value) -> str:
    if isinstance(value, bytes):
        try:
            value = value.decode("utf-8")
        except UnicodeDecodeError:
            raise ObservationError(f"'{key}' is not UTF-8 text") from None
    if not isinstance(value, str):
        raise ObservationError(f"'{key}' must be a string, got {_kind(value)}")
    return value


def _mask(key: str, value) -> bool:
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, np.ndarray) and value.dtype == bool and value.size == 1:
        return bool(value.reshape(()))
    raise ObservationError(f"'{key}' must be a bool, got {_kind(value)}")


@dataclasses.dataclass(frozen=True)
class Adapter:
    """Base: the key names of one layout, and the checks every layout shares."""

    spec: ObservationSpec
    resize: bool = False
    name: str = ""
    state_key: str = "state"
    prompt_key: str = "prompt"

    def keys(self) -> tuple[str, ...]:
        """The observation keys this layout reads (in metadata and errors)."""
        raise NotImplementedError

    def _images(self, msg: Mapping) -> tuple[dict, dict | None]:
        raise NotImplementedError

    def observation(self, msg: Mapping) -> dict:
        """The request's observation keys -> the raw dict `Policy.observation` takes."""
        unknown = sorted(set(msg) - set(self.keys()))
        if unknown:
            raise ObservationError(f"unknown key(s) {unknown} (layout {self.name} reads {', '.join(self.keys())})")
        raw = {}
        images, masks = self._images(msg)
        if images:
            raw["images"] = images
        if masks:
            raw["image_masks"] = masks
        if self.spec.state_dim:
            if self.state_key not in msg:
                raise ObservationError(f"missing key '{self.state_key}' (the checkpoint takes a state)")
            raw["state"] = _state(self.state_key, msg[self.state_key], self.spec)
        if self.spec.takes_prompt:
            if self.prompt_key not in msg:
                raise ObservationError(f"missing key '{self.prompt_key}' (the checkpoint is language-conditioned)")
            raw["prompt"] = _prompt(self.prompt_key, msg[self.prompt_key])
        return raw

    def actions_out(self, actions: np.ndarray) -> np.ndarray:
        """Canonical actions (..., A) -> the layout's convention (float32)."""
        return np.asarray(actions, np.float32)

    def actions_in(self, actions: np.ndarray) -> np.ndarray:
        """Actions (..., A) in the layout's convention -> canonical."""
        return np.asarray(actions, np.float32)


@dataclasses.dataclass(frozen=True)
class LiberoAdapter(Adapter):
    name: str = "libero"
    state_key: str = "observation/state"

    def __post_init__(self):
        missing = [c for c in self.spec.cameras if c not in LIBERO.cameras]
        if missing:
            raise ConfigError(
                f"layout libero sends cameras {sorted(LIBERO.cameras)}; the checkpoint also reads {missing} "
                "(serve it with --layout generic)"
            )

    def keys(self) -> tuple[str, ...]:
        return (*(LIBERO.cameras[c] for c in self.spec.cameras), self.state_key, self.prompt_key)

    def _images(self, msg: Mapping) -> tuple[dict, dict | None]:
        out = {}
        for cam in self.spec.cameras:
            key = LIBERO.cameras[cam]
            if key not in msg:
                raise ObservationError(f"missing key '{key}' (camera '{cam}' of the checkpoint)")
            out[cam] = _image(key, msg[key], self.spec.image_size, self.resize)
        return out, None

    def actions_out(self, actions: np.ndarray) -> np.ndarray:
        return to_dataset_actions(np.asarray(actions, np.float32), LIBERO).astype(np.float32)

    def actions_in(self, actions: np.ndarray) -> np.ndarray:
        a = np.array(actions, np.float32)
        a[..., -1] = LIBERO.gripper.to_canonical(a[..., -1])
        return a


@dataclasses.dataclass(frozen=True)
class GenericAdapter(Adapter):
    name: str = "generic"

    def keys(self) -> tuple[str, ...]:
        cams = ("images", "image_masks") if self.spec.cameras else ()
        return (*cams, self.state_key, self.prompt_key)

    def _images(self, msg: Mapping) -> tuple[dict, dict | None]:
        if not self.spec.cameras:
            return {}, None
        images = msg.get("images")
        if not isinstance(images, Mapping):
            got = "nothing" if images is None else _kind(images)
            raise ObservationError(f"'images' must be a map {{camera: image}} of {list(self.spec.cameras)}, got {got}")
        masks = msg.get("image_masks") or {}
        if not isinstance(masks, Mapping):
            raise ObservationError(f"'image_masks' must be a map {{camera: bool}}, got {_kind(masks)}")
        for where, given in (("images", images), ("image_masks", masks)):
            unknown = sorted(set(given) - set(self.spec.cameras))
            if unknown:
                raise ObservationError(
                    f"'{where}' has unknown camera(s) {unknown} (the checkpoint reads {list(self.spec.cameras)})"
                )
        out = {}
        for cam in self.spec.cameras:
            if cam not in images:
                raise ObservationError(f"missing key 'images/{cam}' (camera '{cam}' of the checkpoint)")
            out[cam] = _image(f"images/{cam}", images[cam], self.spec.image_size, self.resize)
        return out, {c: np.asarray([_mask(f"image_masks/{c}", m)]) for c, m in masks.items()} or None


def make_adapter(layout: str, spec: ObservationSpec, *, resize: bool = False) -> Adapter:
    """The adapter of `layout` ('libero' | 'generic') for a checkpoint's `spec`."""
    if layout == "libero":
        return LiberoAdapter(spec, resize)
    if layout == "generic":
        return GenericAdapter(spec, resize)
    raise ConfigError(f"unknown layout '{layout}' (known: {', '.join(LAYOUTS)})")
