"""Multi-process start-up: find the cluster from the environment and call `jax.distributed.initialize`.

    spec = detect()          # ClusterSpec or None (one process: nothing to do)
    initialize(spec)         # before anything touches a device; then jax.process_index()/process_count()

Where the values come from, first match wins:

    explicit   MINT_COORDINATOR_ADDRESS=host:port, MINT_NUM_PROCESSES, MINT_PROCESS_ID
               [MINT_LOCAL_DEVICE_IDS=0,1]   (what `launch/local.sh` sets; also the CLI flags
               `--coordinator --num-processes --process-id`)
    SLURM      inside an `srun` step of > 1 tasks (SLURM_STEP_ID, SLURM_STEP_NUM_TASKS; `launch/slurm.sh`): jax's
               own SLURM detection reads the node list, SLURM_PROCID and SLURM_LOCALID
    TPU pod    TPU_WORKER_HOSTNAMES with more than one host (a TPU VM slice, `launch/tpu.sh`): jax's TPU
               detection (the GCE metadata server) fills in the rest
    none       a single process (a laptop, one GPU host with all its GPUs in one process)

A half-given explicit triple, a process id outside [0, N) or an address without a port is an error that
names the variable.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping

import jax

from mint_jax.errors import ConfigError

ENV_ADDRESS, ENV_NUM, ENV_ID, ENV_LOCAL = (
    "MINT_COORDINATOR_ADDRESS",
    "MINT_NUM_PROCESSES",
    "MINT_PROCESS_ID",
    "MINT_LOCAL_DEVICE_IDS",
)


@dataclasses.dataclass(frozen=True)
class ClusterSpec:
    source: str  # 'explicit' | 'slurm' | 'tpu'
    coordinator: str | None = None  # host:port (None: jax detects it)
    num_processes: int | None = None
    process_id: int | None = None
    local_device_ids: tuple[int, ...] | None = None


def _int(environ, name: str) -> int:
    try:
        return int(environ[name])
    except ValueError:
        raise ConfigError(f"{name}={environ[name]!r} is not an integer") from None


def explicit(
    coordinator: str | None,
    num_processes: int | None,
    process_id: int | None,
    local_device_ids=None,
    source: str = "explicit",
) -> ClusterSpec:
    given = [v is not None for v in (coordinator, num_processes, process_id)]
    if any(given) and not all(given):
        raise ConfigError(
            f"multi-process start needs all of {ENV_ADDRESS} / {ENV_NUM} / {ENV_ID} (or --coordinator "
            f"--num-processes --process-id); got address={coordinator}, processes={num_processes}, "
            f"id={process_id}"
        )
    host, _, port = str(coordinator).rpartition(":")
    if not host or not port.isdigit():
        raise ConfigError(f"coordinator address {coordinator!r} must be host:port")
    if num_processes < 1 or not 0 <= process_id < num_processes:
        raise ConfigError(f"process id {process_id} must be in [0, {num_processes}) ({ENV_ID} / --process-id)")
    ids = None
    if local_device_ids not in (None, ""):
        ids = (
            tuple(int(x) for x in str(local_device_ids).split(","))
            if isinstance(local_device_ids, str)
            else tuple(int(x) for x in local_device_ids)
        )
    return ClusterSpec(source, coordinator, int(num_processes), int(process_id), ids)


def detect(environ: Mapping[str, str] | None = None) -> ClusterSpec | None:
    env = os.environ if environ is None else environ
    if any(k in env for k in (ENV_ADDRESS, ENV_NUM, ENV_ID)):
        return explicit(
            env.get(ENV_ADDRESS),
            _int(env, ENV_NUM) if ENV_NUM in env else None,
            _int(env, ENV_ID) if ENV_ID in env else None,
            env.get(ENV_LOCAL),
        )
    # inside an `srun` step (SLURM_STEP_ID set), not the batch script itself, which runs once
    if "SLURM_STEP_ID" in env and int(env.get("SLURM_STEP_NUM_TASKS", env.get("SLURM_NTASKS", "1")) or 1) > 1:
        return ClusterSpec("slurm")
    hosts = [h for h in env.get("TPU_WORKER_HOSTNAMES", "").split(",") if h]
    if len(hosts) > 1:
        return ClusterSpec("tpu")
    return None


def initialize(spec: ClusterSpec | None = None, *, environ: Mapping[str, str] | None = None) -> ClusterSpec | None:
    """`jax.distributed.initialize` for `spec` (default: `detect()`); no-op for a single process or when
    jax.distributed is already up. Returns the spec used."""

    spec = detect(environ) if spec is None else spec
    if spec is None:
        return None
    if jax.distributed.is_initialized():
        return spec
    if spec.source == "explicit":
        jax.distributed.initialize(
            coordinator_address=spec.coordinator,
            num_processes=spec.num_processes,
            process_id=spec.process_id,
            local_device_ids=list(spec.local_device_ids) if spec.local_device_ids else None,
        )
    else:  # SLURM / TPU: jax's cluster detection reads the scheduler's environment itself
        jax.distributed.initialize()
    return spec


def add_arguments(p) -> None:
    """`--coordinator --num-processes --process-id` on a command (they override the MINT_* variables)."""
    g = p.add_argument_group("multi-process (see launch/)")
    g.add_argument("--coordinator", metavar="HOST:PORT", help=f"process 0's address (or ${ENV_ADDRESS})")
    g.add_argument("--num-processes", type=int, metavar="N", help=f"processes in the job (or ${ENV_NUM})")
    g.add_argument("--process-id", type=int, metavar="I", help=f"this process, 0..N-1 (or ${ENV_ID})")


def initialize_from_args(args) -> ClusterSpec | None:
    vals = (getattr(args, "coordinator", None), getattr(args, "num_processes", None), getattr(args, "process_id", None))
    if any(v is not None for v in vals):
        return initialize(explicit(*vals))
    return initialize()
