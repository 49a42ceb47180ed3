#!/usr/bin/env bash
# Session 9's speed comparison (results/README.md, "Session 9"; docs/learning.md, "Speed"):
# MAAC, IMAHAC, and IMAHAC with the dissimilarity layer of session 8 (commit a75f87b: every
# sample through the FC), 5 interleaved runs of `uavlds bench learn --threads 2 --rounds 100`.
# Stop or pause training first. Usage: results/session9/bench.sh > results/session9/bench_learn_2threads.txt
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
  echo "== imahac-dense(session 8 code) run $i"; "${dense[@]}" "${bench[@]}" --algo imahac | tail -1
  echo "== imahac run $i"; .venv/bin/uavlds "${bench[@]}" --algo imahac | tail -1
done
rm -r "$old"
