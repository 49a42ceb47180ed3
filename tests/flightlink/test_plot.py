"""``flightlink plot``: a run folder's tlog and decision log into one PNG; one-line errors.

A real flown run folder is plotted in test_flight.py (test_fleet_of_three_flies_a_bundle);
here a folder written with the real log writer and real MAVLink 2 frames checks the frames,
the time axes and the counts exactly.
"""

from __future__ import annotations

import math
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from flhelpers import BIN
from PIL import Image
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from flightlink.config import config_to_dict, load_fleet_config
from flightlink.errors import FlightlinkError
from flightlink.log import DECISIONS, TLOG, DecisionLog
from flightlink.plot import load_flight, plot_flight
from uavlds.config import WorldConfig
from uavlds.config import config_to_dict as world_to_dict

ORIGIN = (1.0, -2.0, 0.0)
UNIT_M = 2.0


def _run_folder(tmp_path: Path, decisions: int = 3, tlog: bool = True) -> Path:
    """A run folder as flightlink writes it: header, a world event, decisions, a summary; a tlog
    with LOCAL_POSITION_NED at 4 Hz of vehicle time (one NaN sample), HEARTBEATs between."""
    run = tmp_path / "demo-v1-x"
    run.mkdir()
    cfg = load_fleet_config(None, 1, {"fleet": "demo", "origin_enu_u": ORIGIN})
    log = DecisionLog(
        run / DECISIONS,
        {"vehicle_id": 1, "config": config_to_dict(cfg), "world": world_to_dict(WorldConfig(unit_m=UNIT_M))},
    )
    log.write({"kind": "event", "what": "world", "episode": 0, "hubs": [[3, 3, 0], [-3, 3, 0]],
               "buildings": [[0, 0, 0, 1, 1, 2]]})  # fmt: skip
    log.write({"kind": "event", "what": "world", "episode": 1, "hubs": [[3, 3, 0], [-3, 3, 0]],
               "buildings": [[0, 0, 0, 1, 1, 2], [2, 2, 0, 3, 4, 1]]})  # fmt: skip
    phases = ["staging"] + ["running"] * (decisions - 1)
    overrides = [[], ["geofence", "accel"], ["geofence"]]
    for k in range(decisions):
        log.write({"kind": "decision", "seq": k, "t_s": 10.0 + 0.5 * k, "phase": phases[k],
                   "overrides": overrides[k % 3], "vel_enu": [1.0, 0.0, 0.0], "pos_enu": [0.5 * k, 0, 3]})  # fmt: skip
    log.write({"kind": "summary", "decisions": {"decisions": decisions}})
    log.close()
    if tlog:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        with open(run / TLOG, "wb") as f:
            for k in range(8):
                # north 4 m, east 2k m, down -6 m; velocity north 2, east 4, down 1 (m/s)
                z = math.nan if k == 5 else -6.0
                for msg in (
                    mavlink.MAVLink_local_position_ned_message(
                        10000 + 250 * k, 4.0, 2.0 * k, z, 2.0, 4.0, 1.0
                    ),
                    mavlink.MAVLink_heartbeat_message(2, 3, 0, 4, 4, 3),
                ):
                    f.write(struct.pack(">Q", 1_700_000_000_000_000 + k) + msg.pack(mav))
    return run


def test_the_tlog_track_is_in_the_world_frame_on_the_vehicle_clock(tmp_path: Path) -> None:
    flight = load_flight(_run_folder(tmp_path))
    assert flight.vehicle_id == 1
    keep = [k for k in range(8) if k != 5]  # the NaN sample is left out
    np.testing.assert_allclose(flight.track_t_s, [10.0 + 0.25 * k for k in keep])
    # ENU u = origin + (east, north, up) m / unit_m
    np.testing.assert_allclose(flight.track[:, 0], [1.0 + k for k in keep])
    np.testing.assert_allclose(flight.track[:, 1], -2.0 + 2.0)
    np.testing.assert_allclose(flight.track[:, 2], 3.0)
    np.testing.assert_allclose(flight.achieved, [[2.0, 1.0, -0.5]] * len(keep))
    np.testing.assert_allclose(flight.t_s, [10.0, 10.5, 11.0])
    assert flight.phases == ["staging", "running", "running"]
    assert {r: c.tolist() for r, c in flight.interventions().items()} == {
        "accel": [0, 1, 1],
        "geofence": [0, 1, 2],
    }
    assert flight.buildings == [(0, 0, 0, 1, 1, 2), (2, 2, 0, 3, 4, 1)]  # each building once
    assert flight.hubs == [((3, 3, 0), (-3, 3, 0))]
    out = plot_flight(flight, tmp_path / "pics" / "f.png")
    with Image.open(out) as img:
        assert img.format == "PNG" and img.size[0] > 800 and img.size[1] > 500


def test_without_a_tlog_the_track_is_the_decisions_positions(tmp_path: Path) -> None:
    flight = load_flight(_run_folder(tmp_path, tlog=False))
    np.testing.assert_allclose(flight.track, [[0, 0, 3], [0.5, 0, 3], [1.0, 0, 3]])
    assert flight.achieved is None
    assert plot_flight(flight, tmp_path / "f.png").stat().st_size > 0


def test_a_folder_without_decisions_is_refused(tmp_path: Path) -> None:
    with pytest.raises(FlightlinkError, match="not a flightlink run folder"):
        load_flight(tmp_path)
    with pytest.raises(FlightlinkError, match="no decisions in this run"):
        load_flight(_run_folder(tmp_path, decisions=0))


def _plot(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(BIN / "flightlink"), "plot", *args], capture_output=True, text=True, timeout=120
    )


def test_the_command_writes_the_png_or_says_why_in_one_line(tmp_path: Path) -> None:
    run = _run_folder(tmp_path)
    out = _plot(str(run))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"picture: {run / 'flight.png'}" and (run / "flight.png").is_file()
    out = _plot(str(run), "--out", str(tmp_path / "elsewhere.png"))
    assert out.returncode == 0 and (tmp_path / "elsewhere.png").is_file()

    (tmp_path / "empty").mkdir()
    (tmp_path / "a-file").write_text("")
    for args, message in (
        ([tmp_path / "empty"], "not a flightlink run folder (no decisions.jsonl)"),
        ([_run_folder(tmp_path / "empty", decisions=0)], "no decisions in this run"),
        ([run, "--out", tmp_path / "a-file" / "f.png"], "cannot write the picture"),
    ):
        out = _plot(*map(str, args))
        assert out.returncode == 2 and out.stderr.count("\n") == 1, out.stderr
        assert message in out.stderr and "Traceback" not in out.stderr
