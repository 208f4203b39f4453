#!/usr/bin/env bash
# Run one mint command on every worker of a TPU VM (a single host or a pod slice), as TPU pods need.
#
#   launch/tpu.sh --tpu NAME --zone ZONE [--project P] [--workdir DIR] [--dry-run] -- \
#       .venv/bin/mint train policy --config mint30m_bridge --workdir gs-fuse/runs/mint30m --resume
#
# Expects: gcloud authenticated on this machine; the checkout (with its .venv, `pip install jax[tpu]`) at
# DIR (default: this checkout's path) on every worker; data and workdir on storage all workers see.
# jax.distributed finds the slice's workers itself (TPU_WORKER_HOSTNAMES, mint_jax/train/distributed.py).
# --dry-run prints the gcloud command instead of running it.
set -euo pipefail

usage() { sed -n '2,11p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
TPU=""; ZONE=""; PROJECT=""; WORKDIR=$(cd "$(dirname "$0")/.." && pwd); DRY=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --tpu) TPU="$2"; shift 2 ;;
    --zone) ZONE="$2"; shift 2 ;;
    --project) PROJECT="$2"; shift 2 ;;
    --workdir) WORKDIR="$2"; shift 2 ;;
    --dry-run) DRY=1; shift ;;
    --) shift; break ;;
    -h|--help) usage ;;
    *) echo "tpu.sh: unknown option $1 (the command goes after --)" >&2; exit 2 ;;
  esac
done
[[ -n "$TPU" && -n "$ZONE" && $# -gt 0 ]] || usage
REMOTE="cd $(printf '%q' "$WORKDIR") && $(printf '%q ' "$@")"
ARGS=(gcloud compute tpus tpu-vm ssh "$TPU" --zone "$ZONE" --worker=all --command "$REMOTE")
[[ -n "$PROJECT" ]] && ARGS+=(--project "$PROJECT")
if [[ "$DRY" == 1 ]]; then
  printf '%q ' "${ARGS[@]}"; echo
  exit 0
fi
command -v gcloud >/dev/null || { echo "tpu.sh: gcloud not found; --dry-run prints the command" >&2; exit 2; }
exec "${ARGS[@]}"
