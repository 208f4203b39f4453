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
