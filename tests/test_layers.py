"""The import contract (`../shared/STYLE.md`, README "Layout"): read from the sources with `ast`, no import run.

Layers, bottom to top (a module may import its own layer and the ones below, never one above):

    0  errors, spectral, sharding, files, hub, overrides, models/, data/   numerics, files, models, data
    1  tokenizer/, interop/                          the tokenizer; readers of foreign formats (openpi, the
                                                     authors' PyTorch SDAT) into our trees
    2  policy/
    3  train/, eval/, sim/, serve/                    serve/: the policy server
    4  configs (the presets, `mint_jax.configs`)
    5  cli, commands/, quickstart                               the `mint` command

Every import counts, also one inside a function. Besides: no circle between modules; `interop/` only reads
foreign formats (it builds no policy and runs no training: nothing above layer 1); imports inside functions
only for the dependencies that are optional or slow to load (so importing a module never needs them);
TensorFlow loaded only by the data layer and the trainers; pyproject's package list is the package's folders.
"""

from __future__ import annotations

import ast
import pathlib
import re
import tomllib

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYERS = {
    "errors": 0,
    "spectral": 0,
    "sharding": 0,
    "files": 0,
    "compile_cache": 0,
    "overrides": 0,
    "hub": 0,
    "models": 0,
    "data": 0,
    "interop": 1,
    "tokenizer": 1,
    "policy": 2,
    "train": 3,
    "eval": 3,
    "sim": 3,
    "serve": 3,
    "configs": 4,
    "cli": 5,
    "commands": 5,
    "quickstart": 5,
}
# imported inside functions on purpose: optional extras, or slow to load and needed by few commands
LAZY_OK = (
    "tensorflow",
    "tensorflow_datasets",
    "mujoco",
    "warp",
    "wandb",
    "matplotlib",
    "PIL",
    "yaml",
    "torch",
    "safetensors",
    "tokenizers",
    "sentencepiece",
    "tqdm",
    "huggingface_hub",
    "av",
    "pyarrow",
    "scipy",
    "brax",
    "tensorboardX",
    "mint_jax.data._tf",
    "mint_jax.sim.mjx_import",
)
# per module: `sim/flags.py` sets XLA_FLAGS, which jax reads once, when it is first imported
LAZY_IN = {"mint_jax.sim.flags": ("jax", "warnings", "importlib.metadata")}


def _modules() -> dict[str, pathlib.Path]:
    mods = {}
    for base, prefix in ((ROOT / "mint_jax", "mint_jax"), (ROOT / "configs", "mint_jax.configs")):
        for f in sorted(base.rglob("*.py")):
            parts = list(f.relative_to(base).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join([prefix] + parts)] = f
    return mods


MODULES = _modules()


def _layer(mod: str) -> int:
    parts = mod.split(".")
    if parts == ["mint_jax"]:
        return 0
    assert parts[1] in LAYERS, f"{mod}: top-level name '{parts[1]}' has no layer in tests/test_layers.py"
    return LAYERS[parts[1]]


def _resolve(name: str) -> str | None:
    """The module an import names (`from pkg import mod` names pkg.mod when that is a module)."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(mod: str):
    """(imported module, line, inside a function) for every mint_jax import of `mod`, plus other imports."""
    path = MODULES[mod]
    tree = ast.parse(path.read_text(), str(path))
    pkg = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
    inner = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            inner.update(id(n) for n in ast.walk(node) if n is not node)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(pkg.split(".")[: len(pkg.split(".")) - node.level + 1] + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        for n in names:
            yield (_resolve(n) if n.startswith("mint_jax") else n), node.lineno, id(node) in inner


def _graph(top_only: bool = False):
    return {
        m: {t for t, _, inner in _imports(m) if t in MODULES and t != m and not (top_only and inner)} for m in MODULES
    }


def _needs_tensorflow() -> set[str]:
    """The modules whose import (their top-level imports, transitively) loads TensorFlow."""
    graph, direct = _graph(top_only=True), set()
    for m in MODULES:
        if any(t.split(".")[0] in ("tensorflow", "tensorflow_datasets") for t, _, inner in _imports(m) if not inner):
            direct.add(m)
    found, changed = set(direct), True
    while changed:
        changed = False
        for m, ts in graph.items():
            if m not in found and ts & found:
                found.add(m)
                changed = True
    return found


TF_MODULES = _needs_tensorflow()


def test_no_upward_import():
    bad = [
        f"{MODULES[m].relative_to(ROOT)}:{line} imports {t} (layer {_layer(m)} -> {_layer(t)})"
        for m in MODULES
        for t, line, _ in _imports(m)
        if t in MODULES and _layer(t) > _layer(m)
    ]
    assert not bad, "imports that run up the layers:\n" + "\n".join(bad)


def test_interop_reads_only():
    bad = [
        f"{MODULES[m].relative_to(ROOT)}:{line} imports {t}"
        for m in MODULES
        if m.startswith("mint_jax.interop")
        for t, line, _ in _imports(m)
        if t in MODULES and _layer(t) > 1
    ]
    assert not bad, "interop/ only reads foreign formats:\n" + "\n".join(bad)


def test_no_import_circle():
    graph, state, stack, circles = _graph(), {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for t in sorted(graph[m]):
            if state.get(t) == 1:
                circles.append(stack[stack.index(t) :] + [t])
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    # a package's __init__ that only re-exports its own modules is not a circle of the code
    circles = [c for c in circles if not any(MODULES[x].name == "__init__.py" for x in c)]
    assert not circles, "import circles:\n" + "\n".join(" -> ".join(c) for c in circles)


def test_function_level_imports_are_optional_or_slow_dependencies():
    """Library modules import at the top; the CLI layer may defer its command modules (`mint --help` stays fast)."""
    bad = []
    for m in MODULES:
        if _layer(m) == 5:
            continue
        for t, line, inner in _imports(m):
            ok_here = LAZY_OK + LAZY_IN.get(m, ()) + tuple(TF_MODULES)
            if inner and not any(t == ok or t.startswith(ok + ".") for ok in ok_here):
                bad.append(f"{MODULES[m].relative_to(ROOT)}:{line} imports {t} inside a function")
    assert not bad, f"{len(bad)} imports inside functions:\n" + "\n".join(bad)


def test_models_tokenizer_policy_sim_eval_import_without_tensorflow():
    """TensorFlow is the data pipeline's: inference, evaluation, a policy server and the trainers' steps (machines
    without TF: the GPU image, whose benchmarks import `train/policy.py`) import it only where they read or write
    RLDS, inside the function that does."""
    assert "mint_jax.data._tf" in TF_MODULES  # the check sees TensorFlow at all
    layers = ("models", "tokenizer", "policy", "sim", "eval", "serve", "interop", "sharding", "spectral", "files")
    layers += ("train",)
    bad = sorted(m for m in TF_MODULES if m.split(".")[1] in layers)
    assert not bad, f"these modules load TensorFlow when imported: {bad}"


def test_pyproject_lists_every_package():
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    folders = {m for m, f in MODULES.items() if f.name == "__init__.py"}
    assert listed == folders, f"pyproject packages {sorted(listed ^ folders)} differ from the package folders"


def test_checker_sees_a_violation(tmp_path, monkeypatch):
    """The checks above can fail: a data module importing the trainer is reported."""
    fake = tmp_path / "fake.py"
    fake.write_text("def f():\n    from mint_jax.train import policy\n")
    monkeypatch.setitem(MODULES, "mint_jax.data.fake", fake)
    bad = [t for t, _, inner in _imports("mint_jax.data.fake") if inner and _layer(t) > _layer("mint_jax.data.fake")]
    assert bad == ["mint_jax.train.policy"]
    assert re.match(r"mint_jax\.train", bad[0])
