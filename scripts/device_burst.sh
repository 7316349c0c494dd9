#!/usr/bin/env bash
# One prepared GPU session on a lent accelerator (run from the repository root there):
#   1. resume training from runs/orstereo_small for $MINUTES (default 8) with bf16 autocast,
#      checkpointing every 2 minutes into $OUT/run (copy it back to runs/orstereo_small after);
#   2. the GPU benchmark table (fp32 and fp16) with the new weights, into $OUT/benchmark.md;
#   3. only with ABLATION_MINUTES > 0: the compute-fixed ablation (training.ablation), that
#      many minutes of wall time per arm, into $OUT/ablation (table in ablation.md).
# Needs only what the device image has (torch, opencv, scikit-image, safetensors): the core
# imports no ROS, and the training loop runs without tqdm.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
out="${OUT:-out/device}"
mkdir -p "$out"
rm -rf "$out/run" && cp -r runs/orstereo_small "$out/run"
nvidia-smi --query-gpu=name,memory.total --format=csv > "$out/gpu.txt" || true
# The run's real pairs (train --real-fraction) live in ../shared/data, which a device copy of
# the working tree may lack: then this burst trains on rendered scenes only, and says so.
real=()
if [ ! -d ../shared/data ]; then
  real=(--real-fraction 0)
  echo "no ../shared/data here: rendered scenes only (--real-fraction 0)" > "$out/real_pairs.txt"
fi
timeout $(( ${MINUTES:-8} * 60 + 90 )) python -m orstereo_ros.train --run-dir "$out/run" \
    --device cuda --minutes "${MINUTES:-8}" --batch-size "${BATCH:-16}" \
    --workers "${WORKERS:-14}" --threads 2 --checkpoint-minutes 2 --validate-every 1000 \
    "${real[@]}" 2>&1 | tr '\r' '\n' | grep -v '^train:' > "$out/train.log" || true
if [ "${BENCHMARK:-1}" = 1 ]; then
  mkdir -p orstereo_ros/weights && cp "$out/run/last.safetensors" orstereo_ros/weights/orstereo_small.safetensors
  timeout 240 python -m orstereo_ros.benchmark --devices cuda --sizes 540p 1080p 4k \
      > "$out/benchmark.md" 2>&1 || true
fi
if [ "${ABLATION_MINUTES:-0}" != 0 ]; then
  timeout $(( ${ABLATION_MINUTES%.*} * 60 * 8 + 300 )) python -m orstereo_ros.training.ablation \
      --device cuda --budget wall --minutes "$ABLATION_MINUTES" --batch-size "${BATCH:-16}" \
      --workers "${WORKERS:-14}" --out "$out/ablation" > "$out/ablation.md" 2>&1 || true
fi
