"""The decision log format: exact float32 round trip, a killed writer's last line, bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flightlink.errors import FlightlinkError
from flightlink.log import DecisionLog, read_log


def test_float32_observations_round_trip_exactly(tmp_path: Path) -> None:
    obs = np.random.default_rng(0).normal(size=84).astype(np.float32) * np.float32(1e3)
    log = DecisionLog(tmp_path / "d.jsonl", {"vehicle_id": 0})
    log.write({"kind": "decision", "seq": 0, "obs": obs, "action": np.int64(3)})
    log.close()
    header, records = read_log(tmp_path / "d.jsonl")
    assert header["vehicle_id"] == 0
    np.testing.assert_array_equal(np.asarray(records[0]["obs"], np.float32), obs)
    assert records[0]["action"] == 3


def test_truncated_last_line_is_skipped(tmp_path: Path) -> None:
    log = DecisionLog(tmp_path / "decisions.jsonl", {"vehicle_id": 1})
    log.write({"kind": "decision", "seq": 0})
    log.close()
    with open(tmp_path / "decisions.jsonl", "a") as f:
        f.write('{"kind": "decision", "seq": 1, "obs": [0.1, ')  # the process died here
    _, records = read_log(tmp_path)  # a run folder works too
    assert [r["seq"] for r in records] == [0]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "no header line"),
        ('{"kind": "decision"}\n', "no header line"),
        ('{"kind":"header","version":9}\n', "log version 9"),
    ],
)
def test_not_a_log(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "decisions.jsonl").write_text(text)
    with pytest.raises(FlightlinkError, match=message):
        read_log(tmp_path)
    with pytest.raises(FlightlinkError, match="cannot read"):
        read_log(tmp_path / "missing.jsonl")
