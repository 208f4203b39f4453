"""Multi-process training: 2 jax.distributed processes x 4 fake CPU devices (started by `launch/local.sh`)
train `sdat_dummy` (data parallel) and `mint4b_dummy` (FSDP, mesh data 2 x fsdp 4: one fsdp group per
process) with the same per-step losses as 1 process x 8 devices on the same mesh (fixed data streams: the
same global batches), and only process 0 writes the workdir's logs."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tests.fixtures import REPO_ROOT, fixtures_root, rlds_path

pytestmark = pytest.mark.multiprocess
MAIN = "import sys; from mint_jax.cli import main; sys.exit(main(sys.argv[1:]))"


def _losses(wd):
    return [json.loads(x)["total"] for x in (wd / "metrics.jsonl").read_text().splitlines()]


def _one_vs_two(tmp_path, args):
    env = {**os.environ, "CUDA_VISIBLE_DEVICES": ""}
    one, two = tmp_path / "one", tmp_path / "two"
    r = subprocess.run([sys.executable, "-c", MAIN, *args, "--workdir", str(one)], capture_output=True, text=True,
                       env={**env, "XLA_FLAGS": "--xla_force_host_platform_device_count=8", "JAX_PLATFORMS": "cpu"},
                       cwd=REPO_ROOT, timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-3000:]
    one_out = r.stdout
    r = subprocess.run(["bash", str(REPO_ROOT / "launch" / "local.sh"), "--num-processes", "2",
                        "--devices-per-process", "4", "--log-dir", str(tmp_path / "logs"), "--",
                        sys.executable, "-c", MAIN, *args, "--workdir", str(two)],
                       capture_output=True, text=True, env=env, cwd=REPO_ROOT, timeout=900)
    logs = "".join(p.read_text()[-2000:] for p in sorted((tmp_path / "logs").glob("*.log")))
    assert r.returncode == 0, logs
    a, b = _losses(one), _losses(two)
    assert len(a) == len(b) > 1
    np.testing.assert_allclose(b, a, rtol=1e-5)
    return one, two, one_out, logs


@pytest.fixture(scope="module")
def root():
    rlds_path("libero_10_no_noops")
    return str(fixtures_root() / "rlds")


def test_sdat_dummy_two_processes_match_one(tmp_path, root):
    _, two, _, _ = _one_vs_two(tmp_path, ["train", "tokenizer", "--config", "sdat_dummy", "--data-root", root,
                                    "--steps", "3", "--log-every", "1", "--data-streams", "2", "--no-progress"])
    assert sorted(p.name for p in (two / "checkpoints").iterdir() if p.name.isdigit()) == ["3"]
    assert sorted(p.name for p in (two / "data_state" / "3").iterdir()) == ["process_0", "process_1"]


def test_mint4b_dummy_fsdp_two_processes_match_one(tmp_path, root):
    from tests.fixtures import untrained_tokenizer

    tok = untrained_tokenizer(tmp_path / "sdat", root)
    _, _, one_out, logs = _one_vs_two(tmp_path, [
        "train", "policy", "--config", "mint4b_dummy", "--tokenizer", str(tok), "--data-root", root, "--batch-size", "8",
        "--steps", "2", "--log-every", "1", "--data-streams", "2", "--fsdp", "4", "--no-progress"])
    for out in (one_out, logs):
        assert "FSDP mesh {'data': 2, 'fsdp': 4}" in out, out[-2000:]
