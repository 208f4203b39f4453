"""LIBERO tasks in MJX (Warp backend): the bundle exported from the reference (`task.py`), robosuite's controller in JAX
(`osc.py`), the batched environment (`env.py`), the task's goal check (`goals.py`)."""
