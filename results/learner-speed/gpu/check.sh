#!/bin/bash
# Issue 23 item 2's GPU figures in one command on a machine with a CUDA GPU: on the device
# tool, after wheels.sh here,
#     run(command="results/learner-speed/gpu/check.sh", carry=[".whl"], timeout_s=540)
# About 6 minutes on one H100 (numba's first compile included). Writes to $OUT (default
# /tmp/gpu-check), at most the device tool's 8 files:
#   machine.txt  nvidia-smi, python, torch and its CUDA, the CPU
#   tests.txt    tests/learn/test_device.py (every learner on CUDA, its run resumed on the
#                CPU) and tests/learn/test_speed.py, with the GPU visible
#   bench.txt    `uavlds bench learn --device cuda` of MAAC and IMAHAC: batch 1024
#                (configs/paper.yaml) and 256 (configs/paper-tuned.yaml), fp32 and bf16 (target:
#                MAAC's batch-1024 round <= 5 ms)
#   train.txt    STEPS (default 50000) env steps of configs/paper-tuned.yaml's MAAC on the GPU:
#                its train.csv's last row and the steps/s that a 1.9M-step run would take
#                (target: <= 30 minutes)
# DEVICE=cpu STEPS=8000 ROUNDS=2 runs the same commands on a CPU (what the tests here check).
cd "$(dirname "$0")/../../.." || exit 1
OUT=${OUT:-/tmp/gpu-check}; DEVICE=${DEVICE:-cuda}; STEPS=${STEPS:-50000}; ROUNDS=${ROUNDS:-20}
PY=${PY:-python3}
mkdir -p "$OUT"
export PYTHONUNBUFFERED=1 PYTHONPATH=$PWD
if compgen -G ".whl/*.whl" > /dev/null; then
  $PY -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/uavlds-site .whl/*.whl || exit 1
  export PYTHONPATH=/tmp/uavlds-site:$PWD
fi
uavlds() { $PY -c "import sys; from uavlds.cli import main; sys.exit(main())" "$@"; }

{ date -u; nvidia-smi 2>&1 | head -15; $PY -c "import sys, torch; print(sys.version); print('torch', torch.__version__, 'cuda', torch.version.cuda, 'available', torch.cuda.is_available()); print(torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'no GPU')"
  lscpu | grep -E "Model name|^CPU\(s\)"; } > "$OUT/machine.txt" 2>&1
cat "$OUT/machine.txt"

$PY -m pytest -q -p no:cacheprovider tests/learn/test_device.py tests/learn/test_speed.py > "$OUT/tests.txt" 2>&1
tail -3 "$OUT/tests.txt"

for algo in maac imahac; do
  for precision in fp32 bf16; do
    for config in configs/paper.yaml configs/paper-tuned.yaml; do
      echo "\$ bench learn --algo $algo --config $config --precision $precision --device $DEVICE"
      uavlds bench learn --algo "$algo" --config "$config" --precision "$precision" --device "$DEVICE" \
          --rounds "$ROUNDS" --json 2>&1 | tail -12
    done
  done
done > "$OUT/bench.txt"
grep -E "^\\$|update round" "$OUT/bench.txt"

run=/tmp/uavlds-gpu-train; rm -rf "$run"
{ echo "\$ train --algo maac --config configs/paper-tuned.yaml --device $DEVICE --steps $STEPS"
  start=$(date +%s)
  uavlds train --algo maac --config configs/paper-tuned.yaml --device "$DEVICE" --steps "$STEPS" --out "$run" --no-progress 2>&1 | tail -5
  end=$(date +%s)
  head -1 "$run/train.csv"; tail -n 1 "$run/train.csv"
  $PY - "$run/train.csv" "$start" "$end" <<'PYEOF'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
if not rows:
    sys.exit("no episode ended: train more STEPS (an episode is 1000 steps of each of 4 worlds)")
last = rows[-1]
steps, train_s = int(last["env_step"]), float(last["collect_s"]) + float(last["update_s"])
print(f"{steps} env steps: collect {float(last['collect_s']):.1f} s, update {float(last['update_s']):.1f} s, "
      f"{steps / train_s:.0f} steps/s of training; 1.9M steps would take {1.9e6 / (steps / train_s) / 60:.1f} min "
      f"(the command's wall: {int(sys.argv[3]) - int(sys.argv[2])} s)")
PYEOF
} > "$OUT/train.txt" 2>&1
cat "$OUT/train.txt" | tail -2
