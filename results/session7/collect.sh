#!/usr/bin/env bash
# Copy session 7's runs of configs/imahac-tuned.yaml (two seeds) into results/session7/,
# tabulate their Score per training episode, and draw them against session 5's copies of MAAC,
# IMAHAC with the paper's readings and session 5's best IMAHAC reading, all on
# configs/paper-tuned.yaml (results/README.md, "Sessions 6 and 7").
# Usage: results/session7/collect.sh   (from the repository root)
set -euo pipefail
out=results/session7
s5=results/session5
.venv/bin/python results/collect_runs.py $out runs/p7_*_s?
.venv/bin/uavlds plot $s5/pbox_maac_s? $s5/pbox_imahac_s? $s5/p5_imahacbest_s? $out/p7_tuned_s? \
  --source train --smooth 10 --metric score --metric uav_collisions --out $out/imahac_tuned.png
