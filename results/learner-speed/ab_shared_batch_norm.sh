#!/usr/bin/env bash
# Session 10's speed comparison (results/README.md, "Session 10"; docs/learning.md, "Speed"):
# MAAC and IMAHAC with each batch normalised once per update step (shared_batch_norm), against
# session 9's code (commit f9dab88) in the same sitting: 5 interleaved runs of
# `uavlds bench learn --threads 2 --rounds 100`.
# Stop or pause training first. Usage: results/session10/bench.sh > results/session10/bench_learn_2threads.txt
set -euo pipefail
old=$(mktemp -d)
git worktree add --detach -q "$old" f9dab88
trap 'git worktree remove --force "$old"' EXIT
# (-c puts the current directory first on sys.path: the old tree goes before it)
before=(.venv/bin/python -c "import sys; sys.path.insert(0, '$old'); import uavlds; assert uavlds.__file__.startswith('$old'); from uavlds.cli import main; sys.exit(main(sys.argv[1:]))")
bench=(bench learn --threads 2 --rounds 100 --json)
"${before[@]}" "${bench[@]}" --algo maac --rounds 5 > /dev/null  # compiles the old tree's env kernels
for i in 1 2 3 4 5; do
  for algo in maac imahac; do
    echo "== $algo, session 9 code, run $i"; "${before[@]}" "${bench[@]}" --algo $algo | tail -1
    echo "== $algo run $i"; .venv/bin/uavlds "${bench[@]}" --algo $algo | tail -1
  done
done
