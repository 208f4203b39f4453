"""MJX simulation: the Panda tabletop scene, delta-EEF control, tasks with scripted experts, the env.

Run MJX on CPU with `XLA_FLAGS=--xla_cpu_use_fusion_emitters=false` set before jax is imported
(otherwise XLA:CPU compiles MJX into code ~500x slower; see ../shared/SIM-NOTES.md).
"""
