"""Training loops, optimizers, checkpoints and logging (`mint train ...`)."""
