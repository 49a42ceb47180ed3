#!/usr/bin/env bash
# Copy session 5's paper-world runs (configs/paper-tuned.yaml plus one algo: change each, see
# results/README.md "Session 5") into results/session5/, with each run's TensorBoard losses as
# losses.csv, and draw the curves and the table of Score per training episode.
# Usage: results/session5/collect.sh   (from the repository root)
set -euo pipefail
out=results/session5
for r in runs/p[1-5]_*_s? runs/pbox_maac_s? runs/pbox_imahac_s?; do
  [ -f "$r/train.csv" ] || continue
  name=$(basename "$r")
  mkdir -p "$out/$name"
  cp "$r/train.csv" "$r/eval.csv" "$r/demo.csv" "$r/config.yaml" "$out/$name/"
  .venv/bin/python - "$r" "$out/$name/losses.csv" <<'PY'
import csv, sys
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
ea = EventAccumulator(sys.argv[1] + "/tb", size_guidance={"scalars": 0})
ea.Reload()
tags = ["losses/entropy", "losses/q_mean", "losses/q_loss"]
series = {t: {e.step: e.value for e in ea.Scalars(t)} for t in tags}
with open(sys.argv[2], "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["env_step", "entropy", "q_mean", "q_loss"])
    for step in sorted(series[tags[0]]):
        w.writerow([step] + [f"{series[t].get(step, float('nan')):.4g}" for t in tags])
PY
done
.venv/bin/python - "$out" > "$out/score_by_steps.md" <<'PY'
"""Score per training episode in 50k-step buckets, and entropy / Q mean over 100k-150k."""
import csv, pathlib, sys
edges = [0, 50_000, 100_000, 150_000, 200_000, 300_000, 400_000, 500_000, 700_000, 1_000_000]
print("| run | " + " | ".join(f"{a // 1000}–{b // 1000}k" for a, b in zip(edges, edges[1:]))
      + " | entropy 100–150k | Q mean 100–150k |")
print("|---" * (len(edges) + 2) + "|")
for d in sorted(pathlib.Path(sys.argv[1]).iterdir()):
    if not (d / "losses.csv").is_file():
        continue
    rows = list(csv.DictReader(open(d / "train.csv")))
    cells = []
    for a, b in zip(edges, edges[1:]):
        s = [float(r["score"]) for r in rows if a <= int(r["env_step"]) < b]
        cells.append(f"{sum(s) / len(s):.2f}" if len(s) >= 10 else "")
    loss = [r for r in csv.DictReader(open(d / "losses.csv")) if 100_000 <= int(r["env_step"]) < 150_000]
    mean = lambda k: f"{sum(float(r[k]) for r in loss) / len(loss):.2f}" if loss else ""
    print(f"| {d.name} | " + " | ".join(cells) + f" | {mean('entropy')} | {mean('q_mean')} |")
PY
plot() { .venv/bin/uavlds plot "$@" --source train --smooth 10 --metric score --metric uav_collisions; }
plot $out/pbox_maac_s? $out/pbox_imahac_s? $out/p1_maac+*_s0 --out $out/one_switch_on.png
plot $out/pbox_maac_s? $out/p1_maac+pre_ln_s0 $out/p4_lnattn_s0 --out $out/pre_ln_placement.png
plot $out/pbox_maac_s? $out/p1_maac+tt_per_s0 $out/p4_perabs_s0 $out/p3_perisb1_s0 $out/p4_persig0_s0 --out $out/tt_per_variants.png
# seed 1 of p5_imahacbest and p4_hybrid stopped early (119k, 146k steps): seed 0 alone, to its end
plot $out/pbox_maac_s? $out/pbox_imahac_s? $out/p5_imahacbest_s0 $out/p4_hybrid_s0 $out/p4_lnattn_s0 $out/p5_imahacnoper_s0 --out $out/imahac_readings.png
