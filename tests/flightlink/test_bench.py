"""`flightlink bench --json`: a short run prints the table and the JSON object last."""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

from flhelpers import BIN


def test_bench_prints_json_last(bundle3: Path) -> None:
    cmd = [
        str(BIN / "flightlink"),
        "bench",
        "--bundle",
        str(bundle3),
        "--decisions",
        "30",
        "--peer-seconds",
        "1",
        "--json",
    ]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=240)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert any("decision latency" in line for line in lines)
    result = json.loads(lines[-1])
    assert set(result["decision_latency_ms"]) >= {"median", "p99"}
    assert set(result["peer_latency_ms"]) == {"5", "50"}
    numbers = [
        result["decision_latency_ms"]["median"],
        result["decision_latency_ms"]["p99"],
        result["startup_s"],
        result["rss_mb"],
        result["peer_latency_ms"]["5"]["p99"],
        result["peer_latency_ms"]["50"]["p99"],
    ]
    assert all(math.isfinite(x) and x > 0 for x in numbers), result


def test_bench_without_a_bundle_is_one_line(tmp_path: Path) -> None:
    out = subprocess.run(
        [str(BIN / "flightlink"), "bench", "--bundle", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2 and "no policy bundle there" in out.stderr and "Traceback" not in out.stderr
