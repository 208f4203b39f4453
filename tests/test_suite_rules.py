"""The suite's own rules (tests/conftest.py): under MINT_REQUIRE_FIXTURES=1 nothing may skip."""

pytest_plugins = ["pytester"]

SUITE = """
import pytest

def test_skips():
    pytest.skip("fixture missing")

def test_importorskip():
    pytest.importorskip("a_package_that_is_not_installed")

@pytest.mark.skip(reason="marked")
def test_marked():
    pass

def test_runs():
    assert True
"""
CONFTEST = "from tests.conftest import pytest_make_collect_report, pytest_runtest_makereport  # noqa: F401\n"


def _run(pytester, monkeypatch, required: bool):
    monkeypatch.setenv("MINT_REQUIRE_FIXTURES", "1" if required else "0")
    pytester.makeconftest(CONFTEST)
    pytester.makepyfile(
        test_suite=SUITE,
        test_module_skip="import pytest\npytest.importorskip('no_such_pkg')\ndef test_never():\n    pass\n",
    )
    return pytester.runpytest_inprocess("-p", "no:cacheprovider", "-p", "no:xdist", "--continue-on-collection-errors")


def test_skips_fail_under_require_fixtures(pytester, monkeypatch):
    res = _run(pytester, monkeypatch, required=True)
    # a skip in the call fails the test; one at setup (a skip mark) or at import (the module) is an error
    res.assert_outcomes(passed=1, failed=2, errors=2)
    res.stdout.fnmatch_lines(["*skipped under MINT_REQUIRE_FIXTURES=1*fixture missing*"])


def test_skips_stay_skips_on_a_users_machine(pytester, monkeypatch):
    res = _run(pytester, monkeypatch, required=False)
    res.assert_outcomes(passed=1, skipped=4)
