#!/bin/bash
# After run.sh: the attention micro-benchmark with fp32's former broadcast sum, and the
# 1-thread batch-1024 rounds again with 12 rounds each (the machine's speed moved between runs).
cd "$(dirname "$0")/../../.." && export PYTHONPATH=$PWD  # the repository root
OUT=results/learner-speed/2026-12-20-gemm
L=/work/wt/sitl-fidelity.lock
m() {  # name, command...
  local name=$1; shift
  flock $L bash -c "{ echo \"\$ $*\"; echo \"uptime before: \$(uptime)\"; $*; echo \"uptime after: \$(uptime)\"; } > $OUT/$name.txt 2>&1"
  echo "$(date -u +%T) done $name"
}
m attention_micro_1thread_b .venv/bin/python results/learner-speed/attention_products.py 1
m maac_b1024_fp32_1thread_b .venv/bin/uavlds bench learn --algo maac --precision fp32 --threads 1 --reference --rounds 12 --json
m imahac_b1024_fp32_1thread_b .venv/bin/uavlds bench learn --algo imahac --precision fp32 --threads 1 --reference --rounds 12 --json
