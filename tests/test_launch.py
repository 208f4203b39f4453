"""Launch scripts (`launch/`): every --dry-run prints exactly what would run; `local.sh` really starts N
jax.distributed processes that find each other through `mint_jax/train/distributed.py`; cluster detection."""

import os
import shlex
import subprocess
import sys

import pytest

from mint_jax.errors import ConfigError
from mint_jax.train import distributed as dist
from tests.fixtures import REPO_ROOT

LAUNCH = REPO_ROOT / "launch"
CMD = [".venv/bin/mint", "train", "policy", "--config", "mint4b_bridge", "--workdir", "/runs/m 4b", "--resume"]


def _sh(script, *args, check=True, env=None):
    p = subprocess.run(["bash", str(LAUNCH / script), *args], capture_output=True, text=True, timeout=300, env=env)
    if check:
        assert p.returncode == 0, p.stderr
    return p


@pytest.mark.parametrize("caller_flags", ["", "--xla_dump_to=/tmp/x --xla_backend_optimization_level=0"])
def test_local_dry_run(caller_flags):
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    if caller_flags:
        env["XLA_FLAGS"] = caller_flags
    args = ("--num-processes", "3", "--devices-per-process", "2", "--port", "4567", "--dry-run", "--", *CMD)
    out = _sh("local.sh", *args, env=env).stdout.splitlines()
    assert len(out) == 3
    xla = f"XLA_FLAGS={caller_flags + ' ' if caller_flags else ''}--xla_force_host_platform_device_count=2"
    for i, line in enumerate(out):
        words = shlex.split(line)  # the line as the shell reads it back
        assert words[:5] == [
            "JAX_PLATFORMS=cpu",
            xla,
            "MINT_COORDINATOR_ADDRESS=127.0.0.1:4567",
            "MINT_NUM_PROCESSES=3",
            f"MINT_PROCESS_ID={i}",
        ], line
        assert words[5:] == CMD


def test_slurm_dry_run_per_gpu_and_per_host():
    s = _sh(
        "slurm.sh",
        "--nodes",
        "4",
        "--gpus-per-node",
        "8",
        "--partition",
        "gpu",
        "--time",
        "2:00:00",
        "--dry-run",
        "--",
        *CMD,
    ).stdout
    for want in (
        "#SBATCH --nodes=4",
        "#SBATCH --ntasks-per-node=8",
        "#SBATCH --gpus-per-node=8",
        "#SBATCH --partition=gpu",
        "#SBATCH --time=2:00:00",
        "#SBATCH --requeue",
        f"cd {REPO_ROOT}",
        r"srun --kill-on-bad-exit=1 --gpus-per-task=1 .venv/bin/mint train policy",
    ):
        assert want in s, want
    assert "--account" not in s
    h = _sh("slurm.sh", "--nodes", "2", "--per-host", "--dry-run", "--", *CMD).stdout
    assert "#SBATCH --ntasks-per-node=1" in h and "--gpus-per-task" not in h


def test_tpu_and_single_host_dry_run():
    t = _sh(
        "tpu.sh", "--tpu", "v5p-64", "--zone", "us-east5-a", "--workdir", "/home/me/mint_jax", "--dry-run", "--", *CMD
    ).stdout
    assert t.startswith("gcloud compute tpus tpu-vm ssh v5p-64 --zone us-east5-a --worker=all --command ")
    assert "cd\\ /home/me/mint_jax\\ \\&\\&\\ .venv/bin/mint" in t
    s = _sh("single_host.sh", "--gpus", "0,1", "--dry-run", "--", *CMD).stdout
    assert "CUDA_VISIBLE_DEVICES=0\\,1" in s and "NCCL_NVLS_ENABLE=0" in s
    assert "--xla_gpu_enable_latency_hiding_scheduler=true" in s and s.rstrip().endswith("--resume")


def test_usage_errors():
    for script in ("local.sh", "slurm.sh", "tpu.sh", "single_host.sh"):
        p = _sh(script, "--bogus", check=False)
        assert p.returncode == 2 and "unknown option --bogus" in p.stderr, script


def test_local_starts_processes_that_find_each_other(tmp_path):
    code = (
        "import jax; from mint_jax.train.distributed import initialize; s = initialize(); "
        "print('RESULT', s.source, jax.process_index(), jax.process_count(), jax.device_count(), "
        "jax.local_device_count())"
    )
    p = _sh(
        "local.sh",
        "--num-processes",
        "2",
        "--devices-per-process",
        "2",
        "--log-dir",
        str(tmp_path),
        "--",
        sys.executable,
        "-c",
        code,
    )
    assert "RESULT explicit 0 2 4 2" in p.stdout
    assert "RESULT explicit 1 2 4 2" in (tmp_path / "process_1.log").read_text()
    bad = _sh(
        "local.sh",
        "--num-processes",
        "2",
        "--log-dir",
        str(tmp_path / "bad"),
        "--",
        sys.executable,
        "-c",
        "import os, sys; sys.exit(3 if os.environ['MINT_PROCESS_ID'] == '1' else 0)",
        check=False,
    )
    assert bad.returncode == 3 and "a process failed" in bad.stderr


def test_detect():
    assert dist.detect({}) is None
    s = dist.detect(
        {
            "MINT_COORDINATOR_ADDRESS": "10.0.0.1:1234",
            "MINT_NUM_PROCESSES": "4",
            "MINT_PROCESS_ID": "3",
            "MINT_LOCAL_DEVICE_IDS": "0,1",
        }
    )
    assert s == dist.ClusterSpec("explicit", "10.0.0.1:1234", 4, 3, (0, 1))
    assert dist.detect({"SLURM_JOB_ID": "7", "SLURM_STEP_ID": "0", "SLURM_STEP_NUM_TASKS": "16"}).source == "slurm"
    assert dist.detect({"SLURM_JOB_ID": "7", "SLURM_NTASKS": "16"}) is None  # the batch script, not an srun step
    assert dist.detect({"TPU_WORKER_HOSTNAMES": "w0,w1,w2,w3"}).source == "tpu"
    assert dist.detect({"TPU_WORKER_HOSTNAMES": "localhost"}) is None
    with pytest.raises(ConfigError, match="needs all of MINT_COORDINATOR_ADDRESS"):
        dist.detect({"MINT_NUM_PROCESSES": "2"})
    with pytest.raises(ConfigError, match=r"process id 2 must be in \[0, 2\)"):
        dist.detect({"MINT_COORDINATOR_ADDRESS": "h:1", "MINT_NUM_PROCESSES": "2", "MINT_PROCESS_ID": "2"})
    with pytest.raises(ConfigError, match="must be host:port"):
        dist.detect({"MINT_COORDINATOR_ADDRESS": "h", "MINT_NUM_PROCESSES": "2", "MINT_PROCESS_ID": "0"})
    with pytest.raises(ConfigError, match="MINT_NUM_PROCESSES='two' is not an integer"):
        dist.detect({"MINT_COORDINATOR_ADDRESS": "h:1", "MINT_NUM_PROCESSES": "two", "MINT_PROCESS_ID": "0"})
