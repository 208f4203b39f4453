"""openpi's wire format: msgpack with numpy arrays, decoded within limits and never with pickle.

    frame = encode({"actions": a_HA, "server_timing": {...}})     # bytes, what openpi-client's `unpackb` reads
    msg = decode(frame, max_frame_bytes=16 << 20)                  # dict; a bad frame raises `WireError`

An array travels as a msgpack map (openpi-client's `msgpack_numpy`, itself after lebedov/msgpack-numpy):

    {b"__ndarray__": True, b"data": <raw bytes>, b"dtype": dtype.str, b"shape": [d0, d1, ...]}
    {b"__npgeneric__": True, b"data": <int | float | bool>, b"dtype": dtype.str}      (a numpy scalar)

Decoding accepts booleans, signed/unsigned integers and floats only (no object, void, complex, string or
datetime dtypes: nothing is ever unpickled), checks that `data` holds exactly shape x itemsize bytes, and
refuses msgpack extension types, non-string map keys, more than one object per frame and frames over the
limit. Arrays are read-only views of the frame's bytes (no copy). Every error is one line naming the field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import msgpack
import numpy as np

from mint_jax.errors import MintError

DEFAULT_MAX_FRAME_BYTES = 16 << 20  # 16 MiB: two 224x224 RGB images are 0.3 MB
ARRAY_KINDS = "biuf"  # bool, int, uint, float
_KIND_NAMES = {"O": "object", "V": "void/structured", "c": "complex", "U": "unicode", "S": "bytes", "M": "datetime"}
_MAX_NDIM = 32


class WireError(MintError):
    """A frame that is not a valid request: malformed msgpack, a bad array encoding, over the size limit."""


def _field(key: str, value, want: type, name: str):
    if not isinstance(value, want):
        raise WireError(f"encoded {name}: '{key}' must be {want.__name__}, got {type(value).__name__}")
    return value


def _dtype(spec, name: str) -> np.dtype:
    """A dtype from its `dtype.str` spelling, refused unless bool / int / uint / float."""
    if not isinstance(spec, str):
        raise WireError(f"encoded {name}: 'dtype' must be a str such as '<f4', got {type(spec).__name__}")
    try:
        dt = np.dtype(spec)
    except (TypeError, ValueError):
        raise WireError(f"encoded {name}: unknown dtype {spec[:40]!r}") from None
    if dt.kind not in ARRAY_KINDS or dt.fields is not None or dt.subdtype is not None:
        kind = _KIND_NAMES.get(dt.kind, dt.kind)
        raise WireError(f"encoded {name}: dtype {spec[:40]!r} ({kind}) is not allowed (bool, int, uint, float only)")
    return dt


def _get(obj: Mapping, key: str):
    """obj[b"key"] (openpi's spelling) or obj["key"] (other msgpack-numpy writers)."""
    if key.encode() in obj:
        return obj[key.encode()]
    if key in obj:
        return obj[key]
    raise WireError(f"encoded array: missing '{key}'")


def _ndarray(obj: Mapping) -> np.ndarray:
    data = _field("data", _get(obj, "data"), bytes, "array")
    dt = _dtype(_get(obj, "dtype"), "array")
    shape = _get(obj, "shape")
    if (
        not isinstance(shape, (list, tuple))
        or len(shape) > _MAX_NDIM
        or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape)
    ):
        raise WireError(f"encoded array: 'shape' must be a list of at most {_MAX_NDIM} ints >= 0, got {shape!r:.60}")
    n = math.prod(shape)
    if n * dt.itemsize != len(data):
        raise WireError(
            f"encoded array: shape {tuple(shape)} of dtype {dt.str} needs {n * dt.itemsize} bytes, data has {len(data)}"
        )
    return np.frombuffer(data, dtype=dt).reshape(shape)


def _npgeneric(obj: Mapping) -> np.generic:
    dt = _dtype(_get(obj, "dtype"), "scalar")
    value = _get(obj, "data")
    if not isinstance(value, (bool, int, float)):
        raise WireError(f"encoded scalar: 'data' of dtype {dt.str} must be a number, got {type(value).__name__}")
    try:
        return dt.type(value)
    except (OverflowError, ValueError, TypeError):
        raise WireError(f"encoded scalar: {value!r:.40} does not fit dtype {dt.str}") from None


def _object_hook(obj: dict):
    if b"__ndarray__" in obj or "__ndarray__" in obj:
        return _ndarray(obj)
    if b"__npgeneric__" in obj or "__npgeneric__" in obj:
        return _npgeneric(obj)
    return obj


def _no_ext(code: int, data: bytes):
    raise WireError(f"msgpack extension type {code} is not allowed")


_UNPACK_ERRORS = {
    msgpack.exceptions.ExtraData: "the frame holds more than one msgpack object",
    msgpack.exceptions.StackError: "msgpack nesting too deep",
    msgpack.exceptions.FormatError: "not msgpack (invalid type byte)",
}


def decode(frame: bytes, *, max_frame_bytes: int = DEFAULT_MAX_FRAME_BYTES) -> dict[str, Any]:
    """A request frame -> its dict (str keys; arrays as read-only numpy arrays). Raises `WireError`."""
    if isinstance(frame, str):
        raise WireError("expected a binary frame (msgpack), got a text frame")
    if len(frame) > max_frame_bytes:
        raise WireError(f"frame of {len(frame)} bytes exceeds the server's limit of {max_frame_bytes} bytes")
    try:
        msg = msgpack.unpackb(frame, raw=False, object_hook=_object_hook, ext_hook=_no_ext, strict_map_key=True)
    except WireError:
        raise
    except (ValueError, TypeError) as e:  # msgpack's UnpackValueError family, UnicodeDecodeError, bad keys
        why = next((m for t, m in _UNPACK_ERRORS.items() if isinstance(e, t)), None) or str(e) or type(e).__name__
        raise WireError(f"malformed msgpack frame: {why}") from None
    if not isinstance(msg, dict):
        raise WireError(f"a request must be a msgpack map (dict), got {type(msg).__name__}")
    bad = [k for k in msg if not isinstance(k, str)]
    if bad:
        raise WireError(f"request keys must be strings, got {bad[0]!r:.40}")
    return msg


def _pack_numpy(obj):
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype.kind not in ARRAY_KINDS:
        raise WireError(f"cannot send dtype {obj.dtype} (bool, int, uint, float only)")
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        return {b"__ndarray__": True, b"data": a.tobytes(), b"dtype": a.dtype.str, b"shape": list(a.shape)}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot encode {type(obj).__name__}")


def encode(obj) -> bytes:
    """A reply (dicts, lists, str, numbers, numpy arrays and scalars) -> one msgpack frame."""
    return msgpack.packb(obj, default=_pack_numpy, use_bin_type=True)
