"""MINT-4B on a (data, fsdp) mesh of 8 fake CPU devices (`benchmarks/mint4b_sharded.py` in a subprocess, so
the device count is set before jax starts): the full-size 3.2B train step compiles with per-device state
≈ total / 8 and nothing allocated; a dummy config trains to the same losses on 2 x 4 as on one device. The
trainer's CLI with `--fsdp` against data parallel, and over two processes: tests/test_multihost_train.py."""

import json
import os
import subprocess
import sys

from tests.fixtures import REPO_ROOT, xla_flags

SCRIPT = REPO_ROOT / "benchmarks" / "mint4b_sharded.py"


def _run(*args, timeout=900):
    env = {**os.environ, "XLA_FLAGS": xla_flags("--xla_force_host_platform_device_count=8"), "CUDA_VISIBLE_DEVICES": ""}
    p = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, env=env, timeout=timeout)
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_full_size_train_step_compiles_sharded():
    r = _run("--devices", "8", "--fsdp", "8", "--batch", "16")
    assert r["mesh"] == {"data": 1, "fsdp": 8}
    assert 3.2e9 < r["params"] < 3.4e9  # SigLIP So400m + Gemma-2B + Gemma-300M + MINT heads
    assert r["state_bytes_total"] > 3 * 4 * 3.2e9  # fp32 params + two AdamW moments
    assert abs(r["per_device_over_total"] - 1 / 8) < 0.005
    # the compiled step's own view of its inputs agrees: the state arguments are ~total / 8
    assert abs(r["xla_memory_per_device"]["argument_size_in_bytes"] / r["state_bytes_total"] - 1 / 8) < 0.005


def test_dummy_losses_on_2x4_mesh_equal_one_device():
    r = _run("--check-losses", "--mesh", "2x4", "--steps", "3")
    assert r["2x4"]["sharded_param_leaves"] > 20 and r["one_device"]["sharded_param_leaves"] == 0
    assert r["max_rel_diff"] < 1e-5, r
