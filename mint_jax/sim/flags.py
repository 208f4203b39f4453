"""XLA flags for MJX on CPU, set before jax is imported (this module imports no jax).

With jax 0.10.x, XLA:CPU's fusion emitters compile MJX into code ~500x slower
(`--xla_cpu_use_fusion_emitters=false` fixes it, ../shared/SIM-NOTES.md). jaxlib 0.11 no longer knows
the flag and aborts on it ("Unknown flag in XLA_FLAGS"), so it is only added for jaxlib < 0.11.
"""

from __future__ import annotations

import os
import sys

FLAG = "--xla_cpu_use_fusion_emitters=false"


def _jaxlib_below(major: int, minor: int) -> bool:
    from importlib.metadata import PackageNotFoundError, version

    try:
        parts = version("jaxlib").split(".")
        return (int(parts[0]), int(parts[1])) < (major, minor)
    except (PackageNotFoundError, ValueError, IndexError):
        return False


def jaxlib_knows_fusion_emitters_flag() -> bool:
    """Whether XLA_FLAGS may carry FLAG (jaxlib < 0.11); the test suite adds it for faster compiles too."""
    return _jaxlib_below(0, 11)


def _flag_given() -> bool:
    return "xla_cpu_use_fusion_emitters" in os.environ.get("XLA_FLAGS", "")


def cpu_mjx_flags() -> bool:
    """Add the flag to XLA_FLAGS when it helps and jax is not imported yet; returns whether it is set."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _flag_given():
        return True
    if "jax" in sys.modules or not jaxlib_knows_fusion_emitters_flag():
        return False
    os.environ["XLA_FLAGS"] = (flags + " " + FLAG).strip()
    return True


def warn_if_slow_cpu() -> None:
    """A warning when MJX will run on XLA:CPU of jax 0.10 without the flag (jax imported before
    `cpu_mjx_flags`, e.g. a script that calls `mint_jax.sim` directly): ~500x slower, silently."""
    import warnings

    if _flag_given() or not _jaxlib_below(0, 11):
        return
    import jax

    if jax.default_backend() == "cpu":
        warnings.warn(
            f"MJX on XLA:CPU with jaxlib < 0.11 and no {FLAG} in XLA_FLAGS runs ~500x slower: set "
            f"XLA_FLAGS={FLAG} before jax is imported, or call mint_jax.sim.flags.cpu_mjx_flags() "
            "first (the `mint` command does)",
            RuntimeWarning,
            stacklevel=3,
        )
