"""XLA's persistent compilation cache for one run folder: a program compiled once is loaded, not compiled again.

    with use(folder):  compiled programs go to (and come from) folder/<this CPU's fingerprint>

The quickstart's refine stage trains the policy stage's own programs again (its train step and its held-batch
evaluation: ≈ 17 s of compilation on a 2-core AMD EPYC, ≈ 1.5 s to load from the cache; 2026-12-25), and a resumed
pipeline compiles nothing it compiled before. JAX keys each entry on the program, the compile options, the
jax/jaxlib version and the device kind; XLA:CPU's code is also specific to the CPU's instruction set (AVX-512 or
not), so the folder is split by a fingerprint of the CPU (its model and flags): a run folder copied to another
machine compiles anew instead of loading code its CPU may not run. By default, programs that compile in under a
second are not written.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pathlib
import platform

import jax

try:  # JAX sets its cache up at the first compile and keeps that folder until the cache is reset (private API)
    from jax._src import compilation_cache as _jax_cache
except ImportError:  # pragma: no cover - another jax layout: the folder then holds from the first compile on
    _jax_cache = None


def cpu_fingerprint(cpuinfo: str | None = None) -> str:
    """12 hex digits of the CPU's vendor, model name and instruction-set flags (of `cpuinfo`, by default Linux's
    /proc/cpuinfo, its first processor), with the platform's machine and processor strings."""
    text = f"{platform.machine()} {platform.processor()}"
    if cpuinfo is None:
        try:
            cpuinfo = pathlib.Path("/proc/cpuinfo").read_text()
        except OSError:
            cpuinfo = ""
    first = cpuinfo.split("\n\n")[0]
    keep = [ln.strip() for ln in first.splitlines() if ln.split(":")[0].strip() in ("vendor_id", "model name", "flags")]
    return hashlib.sha256("\n".join([text, *keep]).encode()).hexdigest()[:12]


@contextlib.contextmanager
def use(folder: str | os.PathLike, min_seconds: float = 1.0):
    """Inside: JAX's persistent compilation cache is folder/<cpu fingerprint> (created; yields that path), for the
    programs that take at least `min_seconds` to compile. After: the setting the process had before (none by
    default)."""
    path = pathlib.Path(folder) / cpu_fingerprint()
    path.mkdir(parents=True, exist_ok=True)
    before = (jax.config.jax_compilation_cache_dir, jax.config.jax_persistent_cache_min_compile_time_secs)
    _point(path, min_seconds)
    try:
        yield path
    finally:
        _point(*before)


def _point(path, min_seconds: float) -> None:
    jax.config.update("jax_compilation_cache_dir", None if path is None else str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_seconds)
    if _jax_cache is not None and hasattr(_jax_cache, "reset_cache"):
        _jax_cache.reset_cache()
