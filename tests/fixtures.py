"""The one helper through which tests find `../shared/fixtures`.

`MINT_FIXTURES` overrides the location (default: `../shared/fixtures` from the repository root).
Where a fixture is missing the test is skipped with a message; with `MINT_REQUIRE_FIXTURES=1` (CI)
it fails instead, so a CI run can never pass by skipping.
"""

import os
import pathlib

import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]


def fixtures_root() -> pathlib.Path:
    return pathlib.Path(os.environ.get("MINT_FIXTURES", REPO_ROOT.parent / "shared" / "fixtures"))


def fixture_path(*parts: str) -> pathlib.Path:
    """Path of a shared fixture; skips (or fails under MINT_REQUIRE_FIXTURES=1) when absent."""
    path = fixtures_root().joinpath(*parts)
    if not path.exists():
        msg = f"fixture {path} not found (set MINT_FIXTURES to the shared fixtures folder)"
        if os.environ.get("MINT_REQUIRE_FIXTURES") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return path


def rlds_path(name: str) -> pathlib.Path:
    """An RLDS fixture: 'bridge_dataset', 'libero_10_no_noops' or 'libero_spatial_no_noops'."""
    return fixture_path("rlds", name)


def require_module(name: str):
    """Import a test-only package (e.g. the MiniLM weights); skips when absent, fails under
    MINT_REQUIRE_FIXTURES=1 (CI installs it)."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError:
        msg = f"package {name} not installed (make test installs it)"
        if os.environ.get("MINT_REQUIRE_FIXTURES") == "1":
            pytest.fail(msg)
        pytest.skip(msg)


def untrained_tokenizer(directory, data_root: str):
    """An `sdat_dummy` SDAT checkpoint at `directory` (random init, the LIBERO fixture's statistics): the
    frozen tokenizer policy-training tests need."""
    import jax
    import jax.numpy as jnp

    from mint_jax.configs.tokenizer import get_preset
    from mint_jax.data import open_dataset
    from mint_jax.data.stats import compute_norm_stats
    from mint_jax.tokenizer.checkpoint import save_tokenizer
    from mint_jax.tokenizer.model import SDAT
    from mint_jax.train.norm_stats import norm_stats_asset

    tcfg = get_preset("sdat_dummy", data_root=data_root)
    stats = compute_norm_stats([open_dataset(s) for s in tcfg.data.datasets], progress=False)
    params = jax.jit(SDAT(tcfg.sdat).init)(jax.random.PRNGKey(0), jnp.zeros((1, tcfg.sdat.horizon, 7)))["params"]
    save_tokenizer(directory, params, tcfg.sdat, norm_stats=norm_stats_asset(tcfg.data, stats), source={"kind": "test"})
    return directory


def xla_flags(*extra: str) -> str:
    """XLA_FLAGS for a test's subprocess: the suite's own (tests/conftest.py: fast compilation) plus `extra`."""
    return " ".join(f for f in (os.environ.get("XLA_FLAGS", ""), *extra) if f)
