#!/bin/bash
# Issue 23's fp32 ratio targets on an idle machine (nothing else of this project running):
# ours against the straightforward MAAC round, alternated in one run, batch 1024 and 256, 1 and 2 threads.
cd "$(dirname "$0")/../../.." && export PYTHONPATH=$PWD  # the repository root
OUT=results/learner-speed/2026-12-21-idle
L=/work/wt/sitl-fidelity.lock
m() {  # name, command...
  local name=$1; shift
  flock $L bash -c "{ echo \"\$ $*\"; echo \"uptime before: \$(uptime)\"; head -1 /proc/stat; $*; head -1 /proc/stat; echo \"uptime after: \$(uptime)\"; } > $OUT/$name.txt 2>&1"
  echo "$(date -u +%T) done $name"
}
for t in 1 2; do
  for a in maac imahac; do
    m ${a}_b1024_fp32_${t}thread .venv/bin/uavlds bench learn --algo $a --precision fp32 --threads $t --reference --rounds 12 --json
    m ${a}_b256_fp32_${t}thread .venv/bin/uavlds bench learn --algo $a --config configs/paper-tuned.yaml --precision fp32 --threads $t --reference --rounds 12 --json
  done
done
