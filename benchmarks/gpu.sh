#!/usr/bin/env bash
# The GPU inference checks in one short call (run on a machine with a CUDA GPU; ~3-5 minutes):
# the numeric equivalence tests on CUDA, then the latency table for paper and small GelFusion,
# reference vs optimised (bf16/fp16, frame cache, FiLM split, fewer steps, compiled UNet with
# CUDA graphs), written to $OUT (or ./bench_out) as JSON and text.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-bench_out}"
mkdir -p "$OUT"
PY="${PY:-.venv/bin/python}"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"
"$PY" - <<'PY' | tee "$OUT/equivalence_cuda.txt"
import copy, torch
from gelfusion.commands.bench import build_policy, observation_stream
dev = torch.device("cuda")
for size in ("small", "paper"):
    ref = build_policy("gelfusion", size, dev)
    for precision in ("fp32", "auto"):
        fast = copy.deepcopy(ref).optimize_for_inference(precision)
        stream_a, stream_b = observation_stream(ref.config, dev), observation_stream(ref.config, dev)
        ref.reset(); fast.reset(); worst = 0.0
        for k in range(4):
            a = ref.predict_action(next(stream_a), seed=k)
            b = fast.predict_action(next(stream_b), seed=k)
            worst = max(worst, (a - b).abs().max().item())
        print(f"{size} {fast.inference_precision}: max |action diff| over 4 calls = {worst:.2e}")
PY
"$PY" benchmarks/inference.py --device cuda --sizes paper small --calls 50 --ddpm \
  --paths reference cache-fp32 optimised optimised-8steps optimised-4steps optimised-2steps optimised-compiled optimised-compiled-4steps \
  --json > "$OUT/inference_cuda.json"
"$PY" - "$OUT/inference_cuda.json" <<'PY' | tee "$OUT/inference_cuda.txt"
import json, sys
from gelfusion.commands.bench import print_table
print_table(json.load(open(sys.argv[1])))
PY
