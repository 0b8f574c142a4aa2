#!/usr/bin/env bash
# The learner-speed measurements on a GPU machine, in one command:
#
#   GCR_TORCH="torch>=2.4,<2.15" bash scripts/setup.sh     # a CUDA build of torch (downloads it)
#   bash benchmarks/gpu.sh
#
# 1. benchmarks/agents.py on CUDA: state SAC and DrQ (two 84x84 cameras) at the paper's settings,
#    eager vs compiled (CUDA graphs: torch.compile mode "reduce-overhead"), fp32 vs bf16;
#    writes benchmarks/results/agents_gpu.{md,csv}.
# 2. benchmarks/runtime.py --paper: the full five-process `gcr train` run with the paper's preset
#    and a DrQ agent for 5 minutes: actor rate vs the raw env, learner updates/s;
#    writes benchmarks/results/runtime_gpu.{md,csv}.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
"$PY" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else "gpu.sh: torch sees no CUDA device; install a CUDA build (GCR_TORCH=...) on a GPU machine")'
command -v nvidia-smi >/dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv
"$PY" benchmarks/agents.py --device cuda --reps 50 --drq-reps 10 --out-name agents_gpu "$@"
"$PY" benchmarks/runtime.py --paper --set agent=drq --minutes 5 --out-name runtime_gpu "$@"
