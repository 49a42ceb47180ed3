#!/usr/bin/env bash
# Copy session 7's runs (configs/imahac-tuned.yaml before and after dissim_shared_grad: false,
# two seeds each, and two single-seed ablations of it) into results/session7/, tabulate their
# Score per training episode, and draw them against session 5's copies of MAAC, IMAHAC with the
# paper's readings and session 5's best IMAHAC reading, all on configs/paper-tuned.yaml
# (results/README.md, "Sessions 6 and 7").
# Usage: results/session7/collect.sh   (from the repository root)
set -euo pipefail
out=results/session7
s5=results/session5
.venv/bin/python results/collect_runs.py $out runs/p7_*_s?
plot() { .venv/bin/uavlds plot "$@" --source train --smooth 10 --metric score --metric uav_collisions; }
plot $s5/pbox_maac_s? $s5/pbox_imahac_s? $s5/p5_imahacbest_s? $out/p7_tuned_s? $out/p7_disown_s? \
  --out $out/imahac_tuned.png
plot $s5/pbox_maac_s? $out/p7_tuned_s? $out/p7_disown_s0 $out/p7_nodis_s0 $out/p7_noper_s0 \
  --out $out/imahac_tuned_ablation.png
