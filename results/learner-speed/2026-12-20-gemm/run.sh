#!/bin/bash
# The 2026-12-20 measurements of results/learner-speed/README.md: one flock hold per command,
# at nice 0, so that no other measurement (the SITL fidelity studies) runs at the same time.
cd "$(dirname "$0")/../../.." && export PYTHONPATH=$PWD  # the repository root
OUT=results/learner-speed/2026-12-20-gemm
L=/work/wt/sitl-fidelity.lock
m() {  # name, command...
  local name=$1; shift
  flock $L bash -c "{ echo \"\$ $*\"; echo \"uptime before: \$(uptime)\"; $*; echo \"uptime after: \$(uptime)\"; } > $OUT/$name.txt 2>&1"
  echo "$(date -u +%T) done $name"
}
# In order of need: each waits for the lock on its own.
m attention_micro_1thread .venv/bin/python results/learner-speed/attention_products.py 1
m maac_b1024_fp32_1thread .venv/bin/uavlds bench learn --algo maac --precision fp32 --threads 1 --reference --rounds 6 --json
m imahac_b1024_fp32_1thread .venv/bin/uavlds bench learn --algo imahac --precision fp32 --threads 1 --reference --rounds 6 --json
m maac_b1024_fp32_2thread .venv/bin/uavlds bench learn --algo maac --precision fp32 --threads 2 --reference --rounds 6 --json
m maac_b256_fp32_1thread .venv/bin/uavlds bench learn --algo maac --config configs/paper-tuned.yaml --precision fp32 --threads 1 --reference --rounds 6 --json
m imahac_b256_fp32_1thread .venv/bin/uavlds bench learn --algo imahac --config configs/paper-tuned.yaml --precision fp32 --threads 1 --reference --rounds 6 --json
m imahac_b1024_fp32_2thread .venv/bin/uavlds bench learn --algo imahac --precision fp32 --threads 2 --reference --rounds 6 --json
m maac_b1024_bf16_1thread .venv/bin/uavlds bench learn --algo maac --threads 1 --reference --rounds 6 --json
m maac_b256_fp32_2thread .venv/bin/uavlds bench learn --algo maac --config configs/paper-tuned.yaml --precision fp32 --threads 2 --reference --rounds 6 --json
m imahac_b256_fp32_2thread .venv/bin/uavlds bench learn --algo imahac --config configs/paper-tuned.yaml --precision fp32 --threads 2 --reference --rounds 6 --json
m maac_b1024_fp32_2thread_omp_passive env OMP_WAIT_POLICY=PASSIVE .venv/bin/uavlds bench learn --algo maac --precision fp32 --threads 2 --reference --rounds 6 --json
m compile_critic_1thread .venv/bin/python results/learner-speed/compile_critic.py 1
