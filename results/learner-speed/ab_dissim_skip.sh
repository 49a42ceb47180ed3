#!/usr/bin/env bash
# What skipping the dissimilarity layer's all-zero samples gains (results/learner-speed/):
# MAAC, IMAHAC, and IMAHAC with the dissimilarity layer as of commit a75f87b (every
# sample through the FC), 5 interleaved runs of `uavlds bench learn --threads 2 --rounds 100`.
# Stop or pause training first. Usage: results/learner-speed/ab_dissim_skip.sh > results/learner-speed/2threads_bf16cpu_dissim_skip.txt
set -euo pipefail
old=$(mktemp -d)
git show a75f87b:uavlds/learn/imahac.py > "$old/imahac.py"
# the current package with DissimilarityLayer.forward taken from the old file
dense=(.venv/bin/python -c "
import sys
import uavlds.learn.imahac as m
ns = {}
exec(compile(open('$old/imahac.py').read(), 'imahac_a75f87b', 'exec'), ns)
m.DissimilarityLayer.forward = ns['DissimilarityLayer'].forward
from uavlds.cli import main
sys.exit(main(sys.argv[1:]))")
bench=(bench learn --threads 2 --rounds 100 --json)
for i in 1 2 3 4 5; do
  echo "== maac run $i"; .venv/bin/uavlds "${bench[@]}" --algo maac | tail -1
  echo "== imahac-dense(commit a75f87b) run $i"; "${dense[@]}" "${bench[@]}" --algo imahac | tail -1
  echo "== imahac run $i"; .venv/bin/uavlds "${bench[@]}" --algo imahac | tail -1
done
rm -r "$old"
