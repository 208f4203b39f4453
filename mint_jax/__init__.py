"""mint_jax: MINT (Mimic Intent, Not Just Trajectories) in JAX/Flax.

Subpackages are imported lazily by their users; importing `mint_jax` itself pulls in neither
TensorFlow nor JAX.

The named presets live in the repository's top-level `configs/` folder and are imported as
`mint_jax.configs` (never as a top-level package `configs`): an installed wheel maps the folder to
`mint_jax/configs` (pyproject's `package-dir`); from a source tree (an editable install, or the
repository on PYTHONPATH as the device runs and benchmarks use it) the finder below resolves the name
to the folder next to this package.
"""

import importlib.abc
import importlib.util
import pathlib
import sys

__version__ = "0.1.0"

_HERE = pathlib.Path(__file__).resolve().parent
_SOURCE_PRESETS = _HERE.parent / "configs"


class _SourcePresetsFinder(importlib.abc.MetaPathFinder):
    """Resolves exactly `mint_jax.configs` to the source tree's `configs/` (its submodules follow its path)."""

    def find_spec(self, name, path=None, target=None):
        if name != "mint_jax.configs":
            return None
        return importlib.util.spec_from_file_location(
            name, _SOURCE_PRESETS / "__init__.py", submodule_search_locations=[str(_SOURCE_PRESETS)]
        )


if not (_HERE / "configs").is_dir() and (_SOURCE_PRESETS / "policy.py").is_file():
    if not any(isinstance(f, _SourcePresetsFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, _SourcePresetsFinder())
