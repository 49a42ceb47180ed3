#!/bin/bash
# waits for the running trials, then runs the next ones
while pgrep -f "run[.]sh results/time-to-score" >/dev/null; do sleep 20; done
exec /work/main/results/time-to-score-small-world/2026-12-21/run.sh "$@"
