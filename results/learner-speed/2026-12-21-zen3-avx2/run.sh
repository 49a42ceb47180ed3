#!/bin/bash
# Issue 23's fp32 ratio targets on an AVX2-only CPU (AMD EPYC family 25 model 1, Zen 3: AVX2 and
# FMA, no AVX-512, no bf16 units), nothing else running (a study's training processes, if any,
# are stopped with SIGSTOP for the time of each command): ours against the straightforward
# MAAC round, alternated in one run, batch 1024 and 256, 1 and 2 threads.
# Usage: run.sh [PATTERN]   (pgrep -f pattern of processes to stop while timing)
cd "$(dirname "$0")/../../.." && export PYTHONPATH=$PWD  # the repository root
OUT=results/learner-speed/2026-12-21-zen3-avx2
m() {  # name, command...
  local name=$1; shift
  local pids=(); [ -n "$PATTERN" ] && pids=($(pgrep -f "$PATTERN" | grep -vx $$)) && kill -STOP "${pids[@]}" 2>/dev/null
  { echo "\$ $*"; echo "uptime before: $(uptime)"; head -1 /proc/stat; "$@"; head -1 /proc/stat; echo "uptime after: $(uptime)"; } > $OUT/$name.txt 2>&1
  [ ${#pids[@]} -gt 0 ] && kill -CONT "${pids[@]}" 2>/dev/null
  echo "$(date -u +%T) done $name"
}
PATTERN=${1:-}
for t in ${THREADS:-1 2}; do
  for a in ${ALGOS:-maac imahac}; do
    m ${a}_b1024_fp32_${t}thread .venv/bin/uavlds bench learn --algo $a --precision fp32 --threads $t --reference --rounds 12 --json
    m ${a}_b256_fp32_${t}thread .venv/bin/uavlds bench learn --algo $a --config configs/paper-tuned.yaml --precision fp32 --threads $t --reference --rounds 12 --json
  done
done
