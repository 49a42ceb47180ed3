"""Config: defaults, the fleet file with per-vehicle overrides, and errors that name the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from flightlink.config import FlightlinkConfig, config_to_dict, load_fleet_config
from flightlink.errors import FlightlinkConfigError

ROOT = Path(__file__).resolve().parents[2]


def test_defaults_are_valid() -> None:
    cfg = FlightlinkConfig()
    assert cfg.setpoints.mode == "velocity" and cfg.link.autopilot == "ardupilot"
    assert config_to_dict(cfg)["safety"]["min_separation_u"] == cfg.safety.min_separation_u


def test_fleet_file_merges_vehicle_overrides(tmp_path: Path) -> None:
    f = tmp_path / "fleet.yaml"
    f.write_text(
        "fleet: demo\n"
        "safety: {min_separation_u: 2, on_exit: land}\n"
        "zenoh: {connect: [tcp/127.0.0.1:7001]}\n"
        "vehicles:\n"
        "  1: {link: {connect: 'tcp:127.0.0.1:5770'}, zenoh: {listen: [tcp/127.0.0.1:7002]}}\n"
    )
    cfg = load_fleet_config(f, 1, {"setpoints": {"mode": "position"}})
    assert cfg.fleet == "demo" and cfg.vehicle_id == 1
    assert cfg.link.connect == "tcp:127.0.0.1:5770"
    assert cfg.zenoh.listen == ("tcp/127.0.0.1:7002",) and cfg.zenoh.connect == ("tcp/127.0.0.1:7001",)
    assert cfg.safety.min_separation_u == 2.0 and cfg.safety.on_exit == "land"
    assert cfg.setpoints.mode == "position"
    other = load_fleet_config(f, 0, {})
    assert other.link.connect == FlightlinkConfig().link.connect


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("safety: {min_separaton_u: 1}", "safety.min_separaton_u: unknown field"),
        ("safety: {min_separation_u: near}", "safety.min_separation_u: must be a finite number"),
        ("setpoints: {mode: accel}", "setpoints.mode: must be one of"),
        ("setpoints: {rate_wall_hz: 2}", "setpoints.rate_wall_hz: must be within"),
        ("origin_enu_u: [1, 2]", "origin_enu_u: must hold 3 values"),
        ("link: {autopilot: inav}", "link.autopilot: must be one of"),
        ("fleet: 'a/b'", "fleet: must be a non-empty name"),
        ("link: [1]", "link: must be a mapping"),
        ("[1, 2", "not valid YAML"),
    ],
)
def test_errors_name_the_field(tmp_path: Path, text: str, message: str) -> None:
    f = tmp_path / "fleet.yaml"
    f.write_text(text)
    with pytest.raises(FlightlinkConfigError, match=message.replace("[", r"\[")) as info:
        load_fleet_config(f, 0, {})
    assert info.value.user_error and str(f) in str(info.value)


def test_missing_file_is_one_line(tmp_path: Path) -> None:
    with pytest.raises(FlightlinkConfigError, match="cannot read fleet config"):
        load_fleet_config(tmp_path / "nope.yaml", 0, {})


def test_example_fleet_config_loads() -> None:
    for path in sorted((ROOT / "configs").glob("fleet-*.yaml")):
        for vid in range(3):
            cfg = load_fleet_config(path, vid, {})
            assert cfg.vehicle_id == vid
