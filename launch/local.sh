#!/usr/bin/env bash
# N processes of one command on this machine, as a multi-host job would run them: a jax.distributed
# coordinator on 127.0.0.1, each process with its own fake CPU devices. For testing the multi-host path.
#
#   launch/local.sh --num-processes 2 [--devices-per-process 4] [--port P] [--log-dir DIR] [--dry-run] -- \
#       .venv/bin/mint train tokenizer --config sdat_dummy --workdir /tmp/sdat
#
# Each process gets MINT_COORDINATOR_ADDRESS=127.0.0.1:P, MINT_NUM_PROCESSES=N, MINT_PROCESS_ID=i,
# JAX_PLATFORMS=cpu and --xla_force_host_platform_device_count=K added to XLA_FLAGS (mint_jax/train/distributed.py
# reads the MINT_* variables). Output: process 0 on this terminal, every process in DIR/process_<i>.log
# (default: a temporary folder). Exit status: the first non-zero one, else 0. --dry-run prints the
# commands and runs nothing.
set -euo pipefail

usage() { sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 2; }
N=""; K=4; PORT=""; LOGDIR=""; DRY=0
while [[ $# -gt 0 ]]; do
  case "$1" in
    --num-processes) N="$2"; shift 2 ;;
    --devices-per-process) K="$2"; shift 2 ;;
    --port) PORT="$2"; shift 2 ;;
    --log-dir) LOGDIR="$2"; shift 2 ;;
    --dry-run) DRY=1; shift ;;
    --) shift; break ;;
    -h|--help) usage ;;
    *) echo "local.sh: unknown option $1 (the command goes after --)" >&2; exit 2 ;;
  esac
done
[[ -n "$N" && $# -gt 0 ]] || usage
[[ "$N" =~ ^[1-9][0-9]*$ && "$K" =~ ^[1-9][0-9]*$ ]] || { echo "local.sh: --num-processes / --devices-per-process must be positive integers" >&2; exit 2; }
if [[ -z "$PORT" ]]; then
  PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
fi

XLA="${XLA_FLAGS:+$XLA_FLAGS }--xla_force_host_platform_device_count=$K"  # the caller's XLA flags are kept
env_of() {  # the environment of process $1, one VAR=VALUE per line
  printf '%s\n' "JAX_PLATFORMS=cpu" "XLA_FLAGS=$XLA" "MINT_COORDINATOR_ADDRESS=127.0.0.1:$PORT" \
    "MINT_NUM_PROCESSES=$N" "MINT_PROCESS_ID=$1"
}

if [[ "$DRY" == 1 ]]; then
  for ((i = 0; i < N; i++)); do
    mapfile -t e < <(env_of "$i")
    echo "$(printf '%q ' "${e[@]}")$(printf '%q ' "$@")"
  done
  exit 0
fi

LOGDIR=${LOGDIR:-$(mktemp -d -t mint_local_XXXX)}
mkdir -p "$LOGDIR"
pids=()
for ((i = 0; i < N; i++)); do
  mapfile -t e < <(env_of "$i")
  if [[ $i == 0 ]]; then  # $! must be the process itself (not a tee), so its status is waited for
    env "${e[@]}" "$@" > >(tee "$LOGDIR/process_$i.log") 2>&1 &
  else
    env "${e[@]}" "$@" > "$LOGDIR/process_$i.log" 2>&1 &
  fi
  pids+=($!)
done
trap 'kill "${pids[@]}" 2>/dev/null || true' INT TERM
rc=0
for pid in "${pids[@]}"; do
  wait "$pid" || { r=$?; [[ $rc == 0 ]] && rc=$r; }
done
[[ $rc == 0 ]] || echo "local.sh: a process failed (status $rc); logs in $LOGDIR" >&2
exit "$rc"
