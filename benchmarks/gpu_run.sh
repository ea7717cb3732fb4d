#!/usr/bin/env bash
# All GPU measurements of benchmarks/ in one call on a GPU machine (device tool):
#   run(command="bash benchmarks/gpu_run.sh", kind="nvidia-h100-x1", timeout_s=590)
# Uses the machine's own python3 with CUDA JAX (the repo's .venv is CPU-only).
# Writes $OUT/scores_gpu.{json,txt} (+ search_gpu.* when optimize/search.py and
# benchmarks/bench_search.py exist) and a log; commit them under benchmarks/results/.
set -u
OUT=${OUT:-benchmarks/results/gpu_out}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 NCCL_NVLS_ENABLE=0
{
  nvidia-smi -L
  python3 -c "import jax, jaxlib; print('jax', jax.__version__, 'jaxlib', jaxlib.__version__, jax.devices())"
} 2>&1 | tee "$OUT/gpu_env.log"
# Spatial float64 at 10^7 is skipped if projected past --max-call-s (see the JSON).
timeout ${SCORES_TIMEOUT:-240} python3 benchmarks/bench_scores.py \
  --kinds planar spatial --dtypes float32 float64 \
  --batches 100000 1000000 10000000 --entries batch_scores --chunk-size 1000000 \
  --repeats 5 --budget-s 4 --max-call-s 10 --reference-count 100 \
  --profile --profile-dtypes float32 --profile-batch 100000 \
  --out "$OUT/scores_gpu" 2>&1 | tee "$OUT/scores_gpu.log"
if [ -z "${SKIP_SEARCH:-}" ] && [ -f optimize/search.py ] && [ -f benchmarks/bench_search.py ]; then
  # One batch size: each size compiles the whole solver again (about a minute).
  timeout ${SEARCH_TIMEOUT:-120} python3 benchmarks/bench_search.py --batches 4096 --restarts 8 --repeats 2 \
    --out "$OUT/search_gpu" 2>&1 | tee "$OUT/search_gpu.log"
fi
exit 0
