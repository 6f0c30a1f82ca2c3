#!/usr/bin/env bash
# The prepared GPU check: MDT training and chunk latency on CUDA, then 20 of CALVIN's chains
# with both cameras rendered by EGL; results under outputs/gpu_check/.
# Run from the repository root on a machine set up with scripts/setup.sh (or its .venv carried over).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-outputs/gpu_check}
mkdir -p "$out"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$out/gpu.txt"
timeout 300 .venv/bin/python scripts/gpu_check.py --device cuda --output "$out/gpu_check.json" \
    --save-checkpoint "$out/random_paper_d" 2>&1 | tee "$out/gpu_check.log"
start=$(date +%s)
timeout 240 .venv/bin/lerobot-eval --policy.path="$out/random_paper_d" --policy.device=cuda \
    --env.type=calvin --env.task=long_horizon --env.renderer=egl --eval.n_episodes=20 --eval.batch_size=10 \
    --output_dir="$out/eval_chains_egl" > "$out/eval_chains_egl.log" 2>&1 || echo "evaluation failed: see $out/eval_chains_egl.log"
echo "20 chains (random paper_d, EGL): $(( $(date +%s) - start )) s" | tee -a "$out/gpu.txt"
