#!/usr/bin/env bash
# One process that drives all (or the listed) GPUs of this host: the FSDP / data-parallel mesh spans them.
#
#   launch/single_host.sh [--gpus 0,1,2,3] [--dry-run] -- \
#       .venv/bin/mint train policy --config mint4b_libero --workdir runs/mint4b --init-from-openpi W/pi05_base
#
# Sets CUDA_VISIBLE_DEVICES (with --gpus), lets jax take 95% of each GPU's memory, turns on XLA's
# latency-hiding scheduler (overlaps FSDP all-gathers with compute) and keeps NVLink multicast off
# (NCCL_NVLS_ENABLE=0). --dry-run prints the command with its environment.
set -euo pipefail

usage() { sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
GPUS=""; DRY=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --gpus) GPUS="$2"; shift 2 ;;
    --dry-run) DRY=1; shift ;;
    --) shift; break ;;
    -h|--help) usage ;;
    *) echo "single_host.sh: unknown option $1 (the command goes after --)" >&2; exit 2 ;;
  esac
done
[[ $# -gt 0 ]] || usage
ENV=(XLA_PYTHON_CLIENT_MEM_FRACTION=0.95 NCCL_NVLS_ENABLE=0
     "XLA_FLAGS=${XLA_FLAGS:+$XLA_FLAGS }--xla_gpu_enable_latency_hiding_scheduler=true")
[[ -n "$GPUS" ]] && ENV+=("CUDA_VISIBLE_DEVICES=$GPUS")
if [[ "$DRY" == 1 ]]; then
  echo "$(printf '%q ' "${ENV[@]}")$(printf '%q ' "$@")"
  exit 0
fi
exec env "${ENV[@]}" "$@"
