#!/usr/bin/env bash
# Copy session 4's paper-world runs (configs/paper-tuned.yaml; runs/pbox_<algo>_s<seed>, and the
# hub-target control runs/phub_maac_s0) into results/session4/ and draw their training curves.
# Usage: results/session4/collect.sh   (from the repository root)
set -euo pipefail
out=results/session4
runs=()
for r in runs/pbox_*_s? runs/phub_maac_s0 runs/lnhead_imahac_s0; do
  name=$(basename "$r")
  mkdir -p "$out/$name"
  cp "$r/train.csv" "$r/eval.csv" "$r/demo.csv" "$r/config.yaml" "$out/$name/"
  case $name in pbox_imahac_s?|pbox_maac_s?) runs+=("$out/$name") ;; esac
done
.venv/bin/uavlds plot "${runs[@]}" --source train --smooth 20 --out $out/paper_tuned_curves_train.png \
  --metric score --metric small_delivered --metric big_delivered --metric uav_collisions
.venv/bin/uavlds plot $out/pbox_maac_s0 $out/phub_maac_s0 --source train --smooth 10 \
  --out $out/travel_target_control.png --metric score --metric return_sum
