"""MINT-4B on a (data, fsdp) mesh of 8 fake CPU devices (`benchmarks/mint4b_sharded.py` in a subprocess, so
the device count is set before jax starts): the full-size 3.2B train step compiles with per-device state
≈ total / 8 and nothing allocated; a dummy config trains to the same losses on 2 x 4 as on one device."""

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


def test_mint_train_policy_fsdp_equals_data_parallel(tmp_path):
    """`mint train policy --config mint4b_dummy --fsdp 4` on 4 fake devices: the state is sharded (read off its
    checkpoint: the 39 leaves of tests/fsdp_layout.py split over `fsdp`, each along its table axis, the other 102
    replicated) and the per-step losses equal the data-parallel run's (`--fsdp 1`, every leaf replicated)."""
    import numpy as np

    from tests import fsdp_layout as fl
    from tests.fixtures import fixtures_root, rlds_path, untrained_tokenizer

    rlds_path("libero_10_no_noops")
    root = str(fixtures_root() / "rlds")
    tok = untrained_tokenizer(tmp_path / "sdat", root)
    env = {**os.environ, "XLA_FLAGS": xla_flags("--xla_force_host_platform_device_count=4"), "CUDA_VISIBLE_DEVICES": ""}
    losses = {}
    for n in (1, 4):
        wd = tmp_path / f"fsdp{n}"
        cmd = [
            sys.executable,
            "-c",
            "import sys; from mint_jax.cli import main; sys.exit(main(sys.argv[1:]))",
            "train",
            "policy",
            "--config",
            "mint4b_dummy",
            "--workdir",
            str(wd),
            "--tokenizer",
            str(tok),
            "--data-root",
            root,
            "--steps",
            "2",
            "--log-every",
            "1",
            "--no-progress",
            "--fsdp",
            str(n),
        ]
        p = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900, cwd=REPO_ROOT)
        assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
        assert ("FSDP mesh {'data': 1, 'fsdp': 4}" in p.stdout) == (n == 4)
        losses[n] = [json.loads(x)["total"] for x in (wd / "metrics.jsonl").read_text().splitlines()]
        state, params = (fl.saved_layout(wd / "checkpoints" / "2" / item) for item in ("train_state", "params"))
        if n == 1:  # data parallel: a 1-D mesh, nothing split
            assert len(state) == fl.STATE_LEAVES and fl.sharded(state) == fl.sharded(params) == {}
            assert {tuple(leaf.mesh.items()) for leaf in state.values()} == {(("data", 4),)}
        else:
            assert len(fl.check_dummy_layout(state, {"data": 1, "fsdp": 4})) == 39
            assert len(fl.check_dummy_layout(params, {"data": 1, "fsdp": 4}, state=False)) == 13
    np.testing.assert_allclose(losses[4], losses[1], rtol=1e-5)
