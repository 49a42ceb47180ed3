#!/usr/bin/env bash
# Copy the paper runs' metric CSVs into results/paper/ and draw their curves.
# Usage: results/collect.sh   (from the repository root; runs/ holds paper_<algo>_s<seed>)
set -euo pipefail
mkdir -p results/paper
runs=()
for r in runs/paper_*_s?; do
  name=$(basename "$r")
  mkdir -p "results/paper/$name"
  cp "$r/train.csv" "$r/eval.csv" "$r/config.yaml" "results/paper/$name/"
  runs+=("results/paper/$name")
done
.venv/bin/uavlds plot "${runs[@]}" --out results/paper_curves_eval.png \
  --metric return_sum --metric score --metric building_collisions --metric uav_collisions
.venv/bin/uavlds plot "${runs[@]}" --source train --smooth 20 --out results/paper_curves_train.png \
  --metric return_sum --metric score --metric building_collisions --metric uav_collisions
