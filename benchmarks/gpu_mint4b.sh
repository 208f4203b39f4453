#!/usr/bin/env bash
# Every MINT-4B GPU measurement of issues 6 and 8 on one GPU, in two stages that each fit a 10-minute
# call (compiles of the full-size programs take ~1 min each). Results go to $OUT (or ./gpu_out) as JSON
# and logs; each benchmark writes its JSON as it goes, so a stage cut off keeps what it measured.
#
#   bash benchmarks/gpu_mint4b.sh a     # latency (settings a, b) + train step, remat nothing_saveable
#   bash benchmarks/gpu_mint4b.sh b     # train step, remat dots_saveable + the scaling script at n = 1
#   bash benchmarks/gpu_mint4b.sh l     # latency levers, setting a: layer loops vs none (layer_unroll 27), the
#                                       # Gemma attention einsum vs cuDNN's fused kernel; batch 8 and 32 throughput
#   bash benchmarks/gpu_mint4b.sh m     # the unrolled program by part, with cuDNN attention, and the looped
#                                       # program with XLA's while loops captured as CUDA graphs
#   bash benchmarks/gpu_mint4b.sh t     # training with SigLIP rematerialised too (2026-12-23): nothing_saveable at
#                                       # batch 16 / 32 / 64, dots_saveable at 16 / 32, with each step's memory table
#   bash benchmarks/gpu_mint4b.sh p     # profiles (2026-12-24): the unrolled latency program (setting a) and the
#                                       # train step (dots_saveable, batch 16) traced and summarised
#                                       # by benchmarks/trace_summary.py (busy / idle device time, kernels by kind)
#   bash benchmarks/gpu_mint4b.sh s     # per-layer weights (models/layer_stack.py) against stacked ones, unrolled,
#                                       # setting a, with XLA's command buffers (CUDA graphs) as by default and off
#   bash benchmarks/gpu_mint4b.sh L     # weight layouts (2026-12-24, sixth session): per-layer and stacked weights, unrolled,
#                                       # setting a, in default layouts and in the layouts XLA picks (`--auto-layout`)
#   bash benchmarks/gpu_mint4b.sh A     # training attention (2026-12-25): the Gemma einsum against cuDNN's fused
#                                       # kernel, dots_saveable at batch 16 / 32 (then call B)
#   bash benchmarks/gpu_mint4b.sh B     # the same at nothing_saveable, batch 64
#   bash benchmarks/gpu_mint4b.sh C     # the same at dots_saveable, batch 32 (80.8 GiB peak: an H200, needs_h200)
#
# XLA_PYTHON_CLIENT_MEM_FRACTION=0.95: with JAX's 0.75 default an 80 GB card offers only 60 GB.
set -u
stage=${1:?usage: gpu_mint4b.sh a|b|l|m|t|p|s|L|A|B|C}
out=${OUT:-gpu_out}
mkdir -p "$out"
export PYTHONPATH=. PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=0.95
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm --format=csv,noheader | tee "$out/card.txt"
run() {  # run NAME SECONDS CMD...: a time limit per benchmark, so the next one still runs
    local name=$1 limit=$2; shift 2
    echo "== $name (limit ${limit}s): $*"
    timeout "$limit" "$@" > "$out/$name.stdout" 2> >(tee "$out/$name.log" >&2)
    echo "== $name: rc $?"
}
case $stage in
  a)
    run latency 280 python benchmarks/mint4b.py --what latency --repeats 20 --out "$out/latency.json"
    run train_nothing 260 python benchmarks/mint4b.py --what train --train-batches 32,64 \
        --train-remat nothing_saveable --train-budget-s 150 --out "$out/train_nothing.json" ;;
  b)
    run train_dots 230 python benchmarks/mint4b.py --what train --train-batches 32,64 \
        --train-remat dots_saveable --train-budget-s 120 --out "$out/train_dots.json"
    run scaling_n1 340 python benchmarks/mint4b_scaling.py --sizes 1 --search-sizes 1 --search-batches 48 \
        --per-device-batch 16 --repeats 5 --timeout-s 165
    cp "$out/scaling_n1.stdout" "$out/scaling_n1.json" 2>/dev/null ;;
  l)
    run levers_loop 230 python benchmarks/mint4b.py --what latency --settings a --repeats 20 --layer-unroll 1 \
        --latency-batches 8,32 --out "$out/levers_loop.json"
    run levers_unroll 330 python benchmarks/mint4b.py --what latency --settings a --repeats 20 --layer-unroll 27 \
        --attention einsum,cudnn --latency-batches 8,32 --out "$out/levers_unroll.json" ;;
  m)  # the unrolled program by part; cuDNN attention; the looped program with while loops as CUDA graphs
    run unroll_parts 260 python benchmarks/mint4b.py --what latency --settings a --repeats 20 --layer-unroll 27 \
        --parts llm_prefix,scales --out "$out/unroll_parts.json"
    run unroll_cudnn 150 python benchmarks/mint4b.py --what latency --settings a --repeats 20 --layer-unroll 27 \
        --attention cudnn --parts "" --out "$out/unroll_cudnn.json"
    XLA_FLAGS="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL" \
    run loop_graphs 120 python benchmarks/mint4b.py --what latency --settings a --repeats 20 --layer-unroll 1 \
        --parts "" --out "$out/loop_graphs.json" ;;
  t)
    run train_nothing 330 python benchmarks/mint4b.py --what train --train-batches 16,32,64 \
        --train-remat nothing_saveable --train-budget-s 250 --out "$out/train_nothing.json"
    run train_dots 230 python benchmarks/mint4b.py --what train --train-batches 16,32 \
        --train-remat dots_saveable --train-budget-s 120 --out "$out/train_dots.json" ;;
  p)
    run prof_latency 300 python benchmarks/mint4b.py --what latency --settings a --repeats 20 --layer-unroll 27 \
        --parts "" --trace /tmp/mint4b_trace --out "$out/prof_latency.json"
    run prof_train 280 python benchmarks/mint4b.py --what train --train-batches 16 --train-remat dots_saveable \
        --train-budget-s 200 --trace /tmp/mint4b_trace --out "$out/prof_train.json"
    for f in /tmp/mint4b_trace/*/plugins/profile/*/perfetto_trace.json.gz; do  # flat: $OUT keeps 2 levels
        [ -f "$f" ] && cp "$f" "$out/$(echo "$f" | cut -d/ -f4).perfetto.json.gz"
    done ;;
  s)
    run split_graphs 330 python benchmarks/mint4b.py --what latency --settings a --repeats 30 --layer-unroll 27 \
        --parts "" --split-layers 0,1 --latency-batches 8 --trace /tmp/mint4b_trace --out "$out/split_graphs.json"
    XLA_FLAGS="--xla_gpu_enable_command_buffer=" \
    run split_nographs 200 python benchmarks/mint4b.py --what latency --settings a --repeats 30 --layer-unroll 27 \
        --parts "" --split-layers 1 --trace /tmp/mint4b_trace_ng --out "$out/split_nographs.json"
    for f in /tmp/mint4b_trace/*split*/plugins/profile/*/perfetto_trace.json.gz; do
        [ -f "$f" ] && cp "$f" "$out/$(echo "$f" | cut -d/ -f4).perfetto.json.gz"
    done ;;
  L)
    run layouts_split 300 python benchmarks/mint4b.py --what latency --settings a --repeats 30 --layer-unroll 27 \
        --parts "" --split-layers 1 --auto-layout 0,1 --latency-batches 8 --out "$out/layouts_split.json"
    run layouts_stacked 240 python benchmarks/mint4b.py --what latency --settings a --repeats 30 --layer-unroll 27 \
        --parts "" --split-layers 0 --auto-layout 1 --out "$out/layouts_stacked.json" ;;
  A)
    run train_attn_dots 540 python benchmarks/mint4b.py --what train --train-batches 16,32 --train-remat dots_saveable \
        --train-attention cudnn,einsum --train-budget-s 400 --out "$out/train_attn_dots.json" ;;
  B)
    run train_attn_nothing 540 python benchmarks/mint4b.py --what train --train-batches 64 \
        --train-remat nothing_saveable --train-attention cudnn,einsum --train-budget-s 400 \
        --out "$out/train_attn_nothing.json" ;;
  C)
    run train_attn_dots32 540 python benchmarks/mint4b.py --what train --train-batches 32 --train-remat dots_saveable \
        --train-attention cudnn,einsum --train-budget-s 400 --out "$out/train_attn_dots32.json" ;;
  *) echo "unknown stage $stage (a | b | l | m | t | p | s | L | A | B | C)"; exit 2 ;;
esac
