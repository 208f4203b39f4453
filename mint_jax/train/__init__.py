"""Training: loops (`tokenizer.py`, `policy.py`), optimizers, checkpoints / resume / preemption (`common.py`),
logging, sharding (`sharding.py`), multi-process start-up (`distributed.py`), model FLOPs (`flops.py`)."""
