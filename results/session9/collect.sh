#!/usr/bin/env bash
# Copy session 9's runs into results/session9/ and draw them (results/README.md, "Session 9"):
# MAAC on configs/paper-tuned.yaml, seeds 0 and 1, resumed to 1.86M env steps (the runs
# p8_maac_s{0,1} began in session 8), and configs/imahac-tuned.yaml with the Huber critic loss
# (runs/p9_huber.yaml), seeds 1 and 3; then the four seeds of imahac-tuned.yaml (sessions 7
# and 8) one line each, their policy entropy and mean Q against MAAC's and the Huber runs'.
# Usage: results/session9/collect.sh   (from the repository root)
set -euo pipefail
out=results/session9
s7=results/session7
s8=results/session8
# the new runs, and session 7's and 8's copies of imahac-tuned.yaml's seeds in one table
.venv/bin/python results/collect_runs.py $out runs/p8_maac_s? runs/p9_huber_s? $s7/p7_disown_s? $s8/p8_tuned_s?
.venv/bin/uavlds plot $s7/p7_disown_s? $s8/p8_tuned_s? $out/p8_maac_s? $out/p9_huber_s? --source losses --per-run --smooth 50 \
  --metric entropy --metric q_mean --out $out/tuned_seeds_losses.png
.venv/bin/uavlds plot $s7/p7_disown_s? $s8/p8_tuned_s? $out/p8_maac_s? --source train --per-run --smooth 10 \
  --metric score --metric big_delivered --out $out/tuned_seeds_score.png
.venv/bin/uavlds plot $out/p8_maac_s? $s7/p7_disown_s? $s8/p8_tuned_s? $out/p9_huber_s? --source train --smooth 10 \
  --metric score --metric uav_collisions --out $out/maac_imahac_huber.png
