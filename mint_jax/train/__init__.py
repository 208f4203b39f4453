"""Training: the trainers (`tokenizer.py`, `policy.py`) and the life cycle they share (`lifecycle.py`),
optimizers, checkpoints / resume / preemption / the step loop (`common.py`), logging, multi-process start-up
(`distributed.py`), model FLOPs (`flops.py`)."""
