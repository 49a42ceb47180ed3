#!/usr/bin/env bash
# Copy session 11's runs into results/session11/ and draw them (results/README.md, "Session 11"):
# imahac-tuned.yaml with two demonstration worlds in four (runs/p10_demo2.yaml, a copy in
# session10/p10_demo2.yaml) on seeds 1 and 3 (to 1.9M steps) and 2 and 4 (begun), and with
# the full importance-sampling correction (runs/p11_is.yaml, a copy here) on seeds 1 and 3;
# the six seeds of imahac-tuned.yaml, the Huber-loss runs and MAAC are read where they are.
# Usage: results/session11/collect.sh   (from the repository root)
set -euo pipefail
out=results/session11
tuned=(results/session7/p7_disown_s? results/session8/p8_tuned_s? results/session10/p9_tuned_s?)
huber=(results/session9/p9_huber_s?)
maac=(results/session9/p8_maac_s?)
new=(runs/p10_demo2_s? runs/p11_is_s?)
.venv/bin/python results/collect_runs.py $out "${new[@]}" "${tuned[@]}" "${huber[@]}" "${maac[@]}"
# The critic's loss, one line per run: it climbs in the seeds that stall or forget.
.venv/bin/uavlds plot "${tuned[@]}" "${maac[@]}" --source losses --metric q_loss --metric q_mean \
  --per-run --smooth 50 --out $out/critic_loss_one_demo.png
.venv/bin/uavlds plot $out/p10_demo2_s? "${huber[@]}" "${maac[@]}" --source losses --metric q_loss \
  --metric q_mean --per-run --smooth 50 --out $out/critic_loss_demo2_huber.png
# Score and big deliveries per training episode, against the same seeds with imahac-tuned.yaml.
.venv/bin/uavlds plot $out/p10_demo2_s? "${tuned[@]}" --source train --per-run --smooth 10 \
  --metric score --metric big_delivered --out $out/demo2.png
.venv/bin/uavlds plot $out/p11_is_s? results/session7/p7_disown_s1 results/session8/p8_tuned_s3 "${huber[@]}" \
  --source train --per-run --smooth 10 --metric score --metric big_delivered --out $out/is.png
