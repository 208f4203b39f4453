"""`mint quickstart`: demos -> SDAT -> MINT policy -> MJX evaluation -> report (`pipeline.py`), with stage
records that make it resumable and consistent (`stages.py`) and the report (`report.py`)."""

from mint_jax.quickstart.pipeline import COST, DEFAULTS, DUMMY, cmd_quickstart, estimate, register, run

__all__ = ["COST", "DEFAULTS", "DUMMY", "cmd_quickstart", "estimate", "register", "run"]
