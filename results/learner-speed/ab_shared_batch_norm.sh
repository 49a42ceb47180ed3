#!/usr/bin/env bash
# What normalising each batch once per update step gains (results/learner-speed/):
# MAAC and IMAHAC with each batch normalised once per update step (shared_batch_norm), against
# the code of commit f9dab88, interleaved on the same machine: 5 interleaved runs of
# `uavlds bench learn --threads 2 --rounds 100`.
# Stop or pause training first. Usage: results/learner-speed/ab_shared_batch_norm.sh > results/learner-speed/2threads_bf16cpu_shared_batch_norm.txt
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
    echo "== $algo, commit f9dab88, run $i"; "${before[@]}" "${bench[@]}" --algo $algo | tail -1
    echo "== $algo run $i"; .venv/bin/uavlds "${bench[@]}" --algo $algo | tail -1
  done
done
