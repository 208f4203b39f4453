#!/usr/bin/env bash
# Issue 29's SDAT row on one GPU: the released tokenizer's round trip (encode + quantise + decode) for each layer
# implementation (`mint_jax.tokenizer.layers.LayerImpl`), all on the same card, in stages that each fit a
# 10-minute call. Results go to $OUT (or ./gpu_out): card.txt, one JSON per step (rewritten after every case, so
# a step cut off keeps what it measured) and one log of every step (all.log).
#
#   bash benchmarks/gpu_sdat.sh survey          # bf16, batch 65,536, round trip: the baseline and every lever
#                                               # alone and combined, each with a kernel profile (time by kind of
#                                               # kernel, top kernels); then fp32 for the baseline and the combos,
#                                               # and bf16 at batch 262,144
#   bash benchmarks/gpu_sdat.sh detail SPEC     # the baseline and SPEC (e.g. conv=lax_dense,attn=reduce): encode,
#                                               # decode and round trip in bf16 and fp32 at 65,536 with bf16
#                                               # profiles; the bf16 round trip at 262,144
#
# FLOPs are not counted here (--cpu-flops off: a CPU compile per program would double the compile time); count
# them on any CPU with `tokenizer_throughput.py --cpu-flops on --impls ...` at a small batch.
set -u
stage=${1:?usage: gpu_sdat.sh survey | detail SPEC}
out=${OUT:-gpu_out}
mkdir -p "$out"
export PYTHONPATH=. PYTHONUNBUFFERED=1 XLA_PYTHON_CLIENT_MEM_FRACTION=0.9
nvidia-smi --query-gpu=name,memory.total,clocks.max.sm,driver_version --format=csv,noheader | tee "$out/card.txt"
python -c 'import jax, jaxlib, flax; print("jax", jax.__version__, "jaxlib", jaxlib.__version__, "flax",
flax.__version__, jax.devices())' | tee -a "$out/card.txt"
step() {  # step NAME SECONDS ARGS...: one benchmark process under a time limit, so the next step still runs
    local name=$1 limit=$2; shift 2
    echo "== $name (limit ${limit}s): $*" | tee -a "$out/all.log"
    timeout "$limit" python benchmarks/tokenizer_throughput.py --cpu-flops off --out "$out/$name.json" "$@" \
        > /dev/null 2> >(tee -a "$out/all.log" >&2)
    echo "== $name: rc $?" | tee -a "$out/all.log"
}
B=default
# the combos first: a step cut off by its time limit keeps them
ALL="$B;conv=shift,norm=onepass,attn=reduce;conv=im2col,norm=onepass,attn=reduce"
ALL="$ALL;conv=lax_dense;conv=shift;conv=im2col;norm=onepass;attn=reduce"
case $stage in
  survey)
    step survey 300 --batches 65536 --dtypes bf16 --modes roundtrip --impls "$ALL" --repeats 5 \
        --profile /tmp/sdat_prof --detail-dtypes bf16 --budget-s 270
    step survey_fp32 90 --batches 65536 --dtypes fp32 --modes roundtrip --repeats 5 --budget-s 70 \
        --impls "$B;conv=shift,norm=onepass,attn=reduce;conv=im2col,norm=onepass,attn=reduce"
    step survey_262k 80 --batches 262144 --dtypes bf16 --modes roundtrip --repeats 3 --budget-s 60 \
        --impls "$B;conv=shift,norm=onepass,attn=reduce" ;;
  detail)
    spec=${2:?detail needs the LayerImpl spec to compare with the baseline}
    step detail 190 --batches 65536 --dtypes bf16,fp32 --modes encode,decode,roundtrip --impls "$B;$spec" \
        --repeats 5 --profile /tmp/sdat_prof --detail-dtypes bf16 --budget-s 160
    step batches 110 --batches 262144 --dtypes bf16 --modes roundtrip --impls "$spec;$B" --repeats 3 \
        --budget-s 80 ;;
  *) echo "unknown stage $stage (survey | detail SPEC)"; exit 2 ;;
esac
