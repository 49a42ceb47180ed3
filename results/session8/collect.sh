#!/usr/bin/env bash
# Copy session 8's runs (configs/imahac-tuned.yaml, seeds 2 and 3) into results/session8/,
# tabulate their Score per training episode, and draw all four seeds of that config (seeds 0
# and 1 from session 7) against session 5's MAAC on configs/paper-tuned.yaml, from the
# training episodes and from the sampled evaluations (results/README.md, "Session 8").
# Usage: results/session8/collect.sh   (from the repository root)
set -euo pipefail
out=results/session8
s5=results/session5
s7=results/session7
.venv/bin/python results/collect_runs.py $out runs/p8_tuned_s?
plot() { .venv/bin/uavlds plot "$@" --smooth 10 --metric score --metric uav_collisions; }
plot $s5/pbox_maac_s? $s7/p7_disown_s? $out/p8_tuned_s? --source train --out $out/imahac_tuned_4seeds.png
.venv/bin/uavlds plot $out/p8_tuned_s? --source eval_sampled --metric score --metric return_sum \
  --out $out/imahac_tuned_eval_sampled.png
