#!/bin/bash
# Appends the time, the load average and /proc/stat's first line (steal: its 8th number)
# to load.log every 5 minutes while the study trains.
cd "$(dirname "$0")" || exit 1
while true; do echo "$(date -u +%FT%TZ) $(cut -d' ' -f1-3 /proc/loadavg) $(head -1 /proc/stat)" >> load.log; sleep 300; done
