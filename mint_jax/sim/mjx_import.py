"""`mujoco.mjx`, imported without the two lines it prints where warp-lang is absent.

mujoco-mjx 4.2 tries `import warp` when it is imported and prints 'Failed to import warp: ...' and
'Failed to import mujoco_warp: ...' to stdout when that fails: noise for every `mint sim` / `mint eval`
/ `mint quickstart` run on the default (pure JAX) backend, which needs no Warp. Anything else the import
prints is passed through. `TabletopEnv(impl='warp')` still raises a clear error without warp-lang.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys

_WARP_LINES = ("Failed to import warp:", "Failed to import mujoco_warp:")


def _import():
    if "mujoco.mjx" in sys.modules:
        return sys.modules["mujoco.mjx"]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        from mujoco import mjx
    for line in buf.getvalue().splitlines():
        if not line.startswith(_WARP_LINES):
            print(line)
    return mjx


mjx = _import()


def require_warp(what: str = "TabletopEnv(impl='warp')") -> None:
    """A clear ImportError where warp-lang is missing; Warp's start-up banner and per-module lines (stdout) are
    silenced unless MINT_WARP_VERBOSE=1 (a benchmark's JSON once came after 200 of them)."""
    try:
        import warp
    except ImportError as e:
        raise ImportError(f"{what} needs warp-lang: pip install 'mint_jax[warp]'") from e
    if not os.environ.get("MINT_WARP_VERBOSE"):
        warp.config.log_level = warp.LOG_WARNING
