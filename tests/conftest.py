"""Suite-wide pytest hooks.

`make test` runs the suite on two pytest-xdist workers, one file per unit (`--dist loadfile`); with
`--no-loadscope-reorder` files are handed out in collection order (xdist otherwise puts the files with
the most tests first), so the few that take minutes (multi-process training, the quickstart) go first
and the short ones fill in around them. Serial runs are unaffected apart from the order.

Much of the suite's time is XLA compiling the same programs again in separate processes: a run killed
and resumed, 1 process against 2, a second quickstart. One JAX persistent compilation cache per pytest
run (a fresh temporary folder, removed at the end; shared by the xdist workers and every subprocess
through the environment) lets each of those compile once. `MINT_TEST_COMPILE_CACHE=0` turns it off;
a folder given there is used (and kept) instead.
"""

import os
import shutil
import sys
import tempfile

import pytest

# the slowest files on the 2-core CI machine (README "Tests"): 1.5-17 minutes each beside the other worker
LONG_FIRST = ("test_quickstart.py", "test_multihost_train.py", "test_exact_resume.py", "test_mint4b_sharded.py",
              "test_sim.py", "test_train_resilience.py", "test_policy_train.py", "test_tokenizer_train.py")

_CACHE_ENV = "JAX_COMPILATION_CACHE_DIR"
_made_cache = None


def pytest_configure(config):
    """Before xdist starts its workers (they inherit os.environ) and before the tests import jax."""
    global _made_cache
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has set the environment
        return
    want = os.environ.get("MINT_TEST_COMPILE_CACHE", "")
    if want == "0" or _CACHE_ENV in os.environ:
        return
    if want:
        os.makedirs(want, exist_ok=True)
        path = want
    else:
        path = _made_cache = tempfile.mkdtemp(prefix="mint-test-xla-")
    os.environ[_CACHE_ENV] = path
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")  # the suite's programs are small
    if "jax" in sys.modules:  # imported by a plugin before the environment was set
        import jax

        jax.config.update("jax_compilation_cache_dir", path)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def pytest_unconfigure(config):
    if _made_cache is not None:
        shutil.rmtree(_made_cache, ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))  # stable: file order kept otherwise


def _required() -> bool:
    return os.environ.get("MINT_REQUIRE_FIXTURES") == "1"


def _as_failure(rep):
    reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
    rep.outcome = "failed"
    rep.longrepr = f"skipped under MINT_REQUIRE_FIXTURES=1, where every test must run: {reason}"


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item, call):
    """Under MINT_REQUIRE_FIXTURES=1 (CI) a skip of any kind (a missing fixture, `importorskip`, a skip mark)
    is a failure, so a CI run cannot pass by skipping."""
    rep = yield
    if _required() and rep.skipped and not hasattr(rep, "wasxfail"):
        _as_failure(rep)
    return rep


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(collector):
    """The same for a whole module skipped at import (a module-level `importorskip`)."""
    rep = yield
    if _required() and rep.skipped:
        _as_failure(rep)
    return rep
