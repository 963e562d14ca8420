#!/usr/bin/env bash
# One self-contained GPU benchmark run (fits one 8-minute call of a GPU machine):
#   bash benchmarks/gpu.sh [OUT_DIR]        # OUT_DIR defaults to $OUT or ./gpu-bench
# 1. installs igavox with its cuda extra from this checkout (skipped when it imports);
# 2. compiles the CPU and CUDA kernels (timed: a fresh machine pays this once);
# 3. runs benchmarks/gpu.py: heart and aorta at 64-512R, sequential and batch, exact and
#    nearest, CPU and GPU in the same process, GPU results checked against the CPU's;
#    and every heart frame at 512R in GPU batch mode.  Writes gpu.json and gpu.md.
# With NUMBA_ENABLE_CUDASIM=1 it runs end to end on tiny sizes (no GPU needed).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-${OUT:-$PWD/gpu-bench}}"
mkdir -p "$out"
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$out/numba-cache}"
py="${PYTHON:-python3}"
t0=$(date +%s)
if ! "$py" -c "import igavox.voxelize.cuda.kernels" 2>/dev/null; then
    "$py" -m pip install -q ".[cuda]" || "$py" -m pip install -q --no-deps --no-build-isolation -e .
fi
"$py" -c "import sys; from igavox.voxelize.cuda import cuda_status; ok, what = cuda_status(); print('GPU:', what); sys.exit(0 if ok else 1)"
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader || true
t1=$(date +%s)
"$py" -m igavox warmup --quiet
t2=$(date +%s)
if [ "${NUMBA_ENABLE_CUDASIM:-0}" = "1" ]; then
    args=(--sizes 8 --demos heart,aorta --frames 1 --all-frames 8 --budget 300)
else
    args=(--sizes 64,128,256,512 --frames 3 --all-frames 512 --budget 330)
fi
"$py" benchmarks/gpu.py --out "$out" "${args[@]}"
t3=$(date +%s)
echo "install $((t1 - t0)) s, CPU kernel warmup $((t2 - t1)) s, benchmark $((t3 - t2)) s" | tee "$out/gpu-times.txt"
