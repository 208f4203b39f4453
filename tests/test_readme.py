"""The README stays a user's page: at most 250 lines, and its concept -> file table names only files that
exist and every module of the package (a folder entry such as `mint_jax/commands/` covers what is in it)."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _table_paths() -> set[str]:
    b, e = README.index("<!-- BEGIN concept-table"), README.index("<!-- END concept-table -->")
    return set(re.findall(r"`((?:mint_jax|configs|launch|benchmarks)/[^`]*)`", README[b:e]))


def test_readme_length():
    n = README.count("\n")
    assert n <= 250, f"README.md has {n} lines (at most 250: dated history goes to docs/results.md)"


def test_concept_table_paths_exist():
    missing = sorted(p for p in _table_paths() if not (ROOT / p).exists())
    assert not missing, f"README concept table names files that do not exist: {missing}"


def test_concept_table_covers_every_module():
    listed = _table_paths()
    folders = tuple(p for p in listed if p.endswith("/"))
    modules = [
        f.relative_to(ROOT).as_posix()
        for base in ("mint_jax", "configs")
        for f in (ROOT / base).rglob("*.py")
        if f.name != "__init__.py"
    ]
    unlisted = sorted(m for m in modules if m not in listed and not m.startswith(folders))
    assert not unlisted, f"modules missing from the README concept table: {unlisted}"
