#!/bin/bash
# after the running trial: IMAHAC on w64u2, then MAAC w64u2 seed 1 (nice 19, one thread)
cd /work/main
while kill -0 30264 2>/dev/null; do sleep 20; done
D=results/time-to-score-small-world/2026-12-21
nice -n 19 .venv/bin/uavlds bench time-to-score --algo imahac --config $D/w64u2.yaml --threads 1 --eval-every 10000 --budget-minutes 90 --json > $D/imahac_w64u2.txt 2>&1
nice -n 19 .venv/bin/uavlds bench time-to-score --algo maac --config $D/w64u2.yaml --seed 1 --threads 1 --eval-every 10000 --budget-minutes 90 --json > $D/maac_w64u2_seed1.txt 2>&1
