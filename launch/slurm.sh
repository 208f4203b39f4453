#!/usr/bin/env bash
# Submit one mint command to SLURM: one process per GPU (default) or per host, started by `srun`.
#
#   launch/slurm.sh --nodes 4 --gpus-per-node 8 [--per-host] [--partition P] [--account A] [--time 48:00:00]
#       [--job-name mint] [--cpus-per-gpu 12] [--output DIR/%j.log] [--dry-run] -- \
#       .venv/bin/mint train policy --config mint30m_bridge --workdir /shared/runs/mint30m --resume
#
# Expects: a shared filesystem holding this checkout, its .venv and the workdir; the data under
# $MINT_DATA on every node. jax.distributed finds the coordinator, process count and id from SLURM's
# environment inside the `srun` step (mint_jax/train/distributed.py). Per-GPU processes get one GPU each
# (--gpus-per-task=1); --per-host runs one process per node that sees all its GPUs. --dry-run prints the
# batch script instead of submitting it. Use `--resume` in the command so a requeued job continues.
set -euo pipefail

usage() { sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
NODES=""; GPUS=8; PER_HOST=0; PART=""; ACCOUNT=""; TIME="24:00:00"; NAME="mint"; CPG=8; OUTPUT="slurm-%j.log"; DRY=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --nodes) NODES="$2"; shift 2 ;;
    --gpus-per-node) GPUS="$2"; shift 2 ;;
    --per-host) PER_HOST=1; shift ;;
    --partition) PART="$2"; shift 2 ;;
    --account) ACCOUNT="$2"; shift 2 ;;
    --time) TIME="$2"; shift 2 ;;
    --job-name) NAME="$2"; shift 2 ;;
    --cpus-per-gpu) CPG="$2"; shift 2 ;;
    --output) OUTPUT="$2"; shift 2 ;;
    --dry-run) DRY=1; shift ;;
    --) shift; break ;;
    -h|--help) usage ;;
    *) echo "slurm.sh: unknown option $1 (the command goes after --)" >&2; exit 2 ;;
  esac
done
[[ -n "$NODES" && $# -gt 0 ]] || usage
REPO=$(cd "$(dirname "$0")/.." && pwd)
if [[ "$PER_HOST" == 1 ]]; then
  TASKS=1; SRUN_GPU=""; CPUS=$((CPG * GPUS))
else
  TASKS=$GPUS; SRUN_GPU=" --gpus-per-task=1"; CPUS=$CPG
fi
CMD=$(printf '%q ' "$@")
SCRIPT=$(cat <<EOS
#!/bin/bash
#SBATCH --job-name=$NAME
#SBATCH --nodes=$NODES
#SBATCH --ntasks-per-node=$TASKS
#SBATCH --gpus-per-node=$GPUS
#SBATCH --cpus-per-task=$CPUS
#SBATCH --time=$TIME
#SBATCH --output=$OUTPUT
#SBATCH --requeue${PART:+
#SBATCH --partition=$PART}${ACCOUNT:+
#SBATCH --account=$ACCOUNT}
set -euo pipefail
cd $REPO
# SIGTERM reaches every task on preemption / time limit: mint finishes its step, checkpoints, exits 0
srun --kill-on-bad-exit=1$SRUN_GPU $CMD
EOS
)
if [[ "$DRY" == 1 ]]; then
  echo "$SCRIPT"
  exit 0
fi
command -v sbatch >/dev/null || { echo "slurm.sh: sbatch not found (not a SLURM login node?); --dry-run prints the script" >&2; exit 2; }
echo "$SCRIPT" | sbatch
