#!/usr/bin/env bash
# Copy session 5's paper-world runs (configs/paper-tuned.yaml plus one algo: change each, see
# results/README.md "Session 5") into results/session5/, with each run's TensorBoard losses as
# losses.csv, and draw the curves and the table of Score per training episode.
# Usage: results/session5/collect.sh   (from the repository root)
set -euo pipefail
out=results/session5
.venv/bin/python results/collect_runs.py $out runs/p[1-5]_*_s? runs/pbox_maac_s? runs/pbox_imahac_s?
plot() { .venv/bin/uavlds plot "$@" --source train --smooth 10 --metric score --metric uav_collisions; }
plot $out/pbox_maac_s? $out/pbox_imahac_s? $out/p1_maac+*_s0 --out $out/one_switch_on.png
plot $out/pbox_maac_s? $out/p1_maac+pre_ln_s0 $out/p4_lnattn_s0 --out $out/pre_ln_placement.png
plot $out/pbox_maac_s? $out/p1_maac+tt_per_s0 $out/p4_perabs_s0 $out/p3_perisb1_s0 $out/p4_persig0_s0 --out $out/tt_per_variants.png
# seed 1 of p5_imahacbest and p4_hybrid stopped early (119k, 146k steps): seed 0 alone, to its end
plot $out/pbox_maac_s? $out/pbox_imahac_s? $out/p5_imahacbest_s0 $out/p4_hybrid_s0 $out/p4_lnattn_s0 $out/p5_imahacnoper_s0 --out $out/imahac_readings.png
