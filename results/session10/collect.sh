#!/usr/bin/env bash
# Copy session 10's runs into results/session10/ and draw them (results/README.md, "Session 10"):
# seeds 4 and 5 of configs/imahac-tuned.yaml (runs/p9_tuned_s{4,5}, begun in session 9), with
# seeds 0-3 (sessions 7 and 8) and MAAC (session 9) one line each, and the demonstration runs
# (runs/p10_demo2.yaml: imahac-tuned.yaml with two demonstration worlds in four), if present.
# Usage: results/session10/collect.sh   (from the repository root)
set -euo pipefail
out=results/session10
tuned=(results/session7/p7_disown_s? results/session8/p8_tuned_s?)
maac=(results/session9/p8_maac_s?)
demo=$(ls -d runs/p10_demo2_s? 2>/dev/null || true)
.venv/bin/python results/collect_runs.py $out runs/p9_tuned_s4 runs/p9_tuned_s5 $demo "${tuned[@]}" "${maac[@]}"
.venv/bin/uavlds plot "${tuned[@]}" $out/p9_tuned_s? "${maac[@]}" --source train --per-run --smooth 10 \
  --metric score --metric big_delivered --out $out/six_seeds_score.png
if [ -n "$demo" ]; then
  .venv/bin/uavlds plot results/session8/p8_tuned_s3 results/session7/p7_disown_s1 $out/p10_demo2_s? "${maac[@]}" \
    --source train --per-run --smooth 10 --metric score --metric big_delivered --out $out/demo2.png
fi
