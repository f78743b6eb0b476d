#!/usr/bin/env bash
# SRL and SB3 SAC training throughput on a CUDA GPU at fp32 and bf16 (docs/performance.md, "CUDA"), in one short
# run recorded apart from the CPU figures: the GPU's name, then benchmarks/throughput.py's tables and raw JSON.
#   benchmarks/cuda_throughput.sh [RESULTS_DIR]     # default benchmarks/results/performance; needs the package installed
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-benchmarks/results/performance}"
mkdir -p "$out"
python -c "import sys, torch; sys.exit(0 if torch.cuda.is_available() else 'torch sees no CUDA device: run this on a GPU')"
{
    nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
    python -c "import torch, stable_baselines3 as sb3; print(f'torch {torch.__version__} (CUDA {torch.version.cuda}), SB3 {sb3.__version__}')"
    nproc
} | tee "$out/throughput_cuda.txt"
python benchmarks/throughput.py --device cuda --envs Pendulum-v1 Hopper-v5 --threads 1 --js 4 16 \
    --precision fp32 bf16 --updates 1000 --json "$out/throughput_cuda.json" | tee -a "$out/throughput_cuda.txt"
