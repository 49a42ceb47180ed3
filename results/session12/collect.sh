#!/usr/bin/env bash
# Copy session 12's runs into results/session12/ and draw them (results/README.md, "Session 12"):
# seeds 0 and 2 of configs/imahac-tuned.yaml (with the importance-sampling correction) in fp32
# (p12_fp32.yaml here: this session's CPU has no bf16 units), against seeds 1 and 3
# of the same file (session 11, bf16), the six seeds without the correction, and MAAC.
# Usage: results/session12/collect.sh   (from the repository root)
set -euo pipefail
out=results/session12
is=(results/session11/p11_is_s?)
tuned=(results/session7/p7_disown_s? results/session8/p8_tuned_s? results/session10/p9_tuned_s?)
maac=(results/session9/p8_maac_s?)
.venv/bin/python results/collect_runs.py $out runs/p12_tunedis_s? "${is[@]}" "${tuned[@]}" "${maac[@]}"
.venv/bin/uavlds plot $out/p12_tunedis_s? "${is[@]}" "${tuned[@]}" --source train --per-run --smooth 10 \
  --metric score --metric big_delivered --out $out/is_four_seeds.png
.venv/bin/uavlds plot $out/p12_tunedis_s? "${is[@]}" "${tuned[@]}" --source losses --metric q_loss \
  --metric entropy --per-run --smooth 50 --out $out/is_four_seeds_losses.png
