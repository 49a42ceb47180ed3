#!/bin/bash
# Two time-to-score runs at once, one torch thread each (one core each), for exploring
# configs: run.sh with THREADS=1 and a budget of the process's CPU minutes (at one thread on
# its own core a run's wall time is its CPU time).
# Usage: pair.sh ALGO CONFIG NAME SEED_A SEED_B [BUDGET_CPU_MINUTES]
here=$(dirname "$0")
for seed in "$4" "$5"; do
  THREADS=1 CLOCK=cpu BUDGET=${6:-12} "$here/run.sh" "$1" "$2" "$3" "$seed" &
done
wait
