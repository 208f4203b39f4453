"""MJX simulation: the Panda tabletop scene (`scene.py`), delta-EEF control (`control.py`), tasks with
scripted experts (`tasks.py`), the brax-API environment (`env.py`), demonstrations to RLDS
(`demos.py`, `mint sim demos`), CPU frames / GIFs (`render.py`) and a jittable ray-cast camera
(`raycam.py`).

Run MJX on CPU with `XLA_FLAGS=--xla_cpu_use_fusion_emitters=false` set before jax is imported
(otherwise XLA:CPU compiles MJX into code ~500x slower; see ../shared/SIM-NOTES.md); the `mint sim`,
`mint eval` and `mint quickstart` commands set it themselves.
"""
