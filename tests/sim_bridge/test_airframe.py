"""The JSBSim airframe and its controller (no MAVLink)."""

from __future__ import annotations

import math
import os

import pytest

from sim_bridge.airframe import (
    MASS_KG,
    ROTOR_MAX_THRUST_N,
    SKID_HEIGHT_M,
    Airframe,
    Controller,
    GeoOrigin,
    Setpoint,
    sqrt_controller,
)


def fly(af: Airframe, ctl: Controller, sp: Setpoint, seconds: float) -> None:
    dt = af.dt_s * 5
    for _ in range(round(seconds / dt)):
        af.read()
        ctl.update(af, sp, dt)
        for _ in range(5):
            af.step()
    af.read()


def test_model_properties_exist_and_read_back(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # any output file would land here
    af = Airframe(GeoOrigin(), (4.0, -2.0, 0.0))
    fdm = af.fdm
    # JSBSim creates misspelled properties silently: check that the model declares what we drive
    pm = fdm.get_property_manager()
    for prop in (
        "fcs/esc-cmd[0]",
        "fcs/esc-cmd[3]",
        "fcs/rate-cmd-p-rps",
        "fcs/thrust-cmd-n",
        "fcs/mix-engage",
        "fcs/mix-esc[3]",
        "external_reactions/rotor_yaw/magnitude-lbsft",
    ):
        assert pm.get_node(prop, False) is not None, prop
    assert pm.get_node("fcs/esc-cmd-typo", False) is None
    af.command_escs((0.5, 0.6, 0.7, 0.8))
    assert [fdm[f"fcs/esc-cmd[{i}]"] for i in range(4)] == pytest.approx([0.5, 0.6, 0.7, 0.8])
    assert fdm["fcs/mix-engage"] == 0.0
    for _ in range(250):
        af.step()
    # rotor thrust follows T = T_MAX s^2 through the 25 ms lag (settled after 1 s), as an external force in lbf
    assert fdm["fcs/rotor-speed-norm[2]"] == pytest.approx(0.7, abs=1e-3)
    assert fdm["external_reactions/rotor3/magnitude"] == pytest.approx(
        ROTOR_MAX_THRUST_N * 0.49 * 0.2248089, rel=1e-3
    )
    af.command_rates(0.1, 0.2, 0.3, 12.0)
    assert (fdm["fcs/rate-cmd-p-rps"], fdm["fcs/rate-cmd-r-rps"], fdm["fcs/thrust-cmd-n"]) == (0.1, 0.3, 12.0)
    assert os.listdir(tmp_path) == []  # the model writes no CSV and opens no output


def test_rests_on_its_skids_where_placed():
    af = Airframe(GeoOrigin(), (4.0, -2.0, 0.0))
    for _ in range(500):
        af.step()
    s = af.read()
    assert s.pos_ned_m[:2] == pytest.approx((4.0, -2.0), abs=1e-3)
    assert s.height_agl_m == pytest.approx(SKID_HEIGHT_M, abs=0.01)
    assert s.accel_body_mss == pytest.approx((0.0, 0.0, -9.80665), abs=0.02)


def test_hover_takeoff_and_position_hold():
    af, ctl = Airframe(GeoOrigin()), Controller()
    ctl.reset(0.0)
    fly(af, ctl, Setpoint(pos_ned_m=(0.0, 0.0, -5.0)), 8.0)
    s = af.state
    assert s.pos_ned_m == pytest.approx((0.0, 0.0, -5.0), abs=0.05)
    assert math.hypot(*s.vel_ned_mps) < 0.05
    # hover: four rotors carry the weight
    thrust = sum(af.fdm[f"fcs/rotor-thrust-n[{i}]"] for i in range(4))
    assert thrust == pytest.approx(MASS_KG * 9.80665, rel=0.02)


def test_velocity_tracking_and_yaw_hold_in_wind():
    af, ctl = Airframe(GeoOrigin()), Controller()
    ctl.reset(0.0)
    fly(af, ctl, Setpoint(pos_ned_m=(0.0, 0.0, -5.0)), 6.0)
    af.set_wind((3.0, 0.0, 0.0))  # 3 m/s from the south
    fly(af, ctl, Setpoint(vel_ned_mps=(0.0, 2.0, 0.0)), 6.0)
    s = af.state
    assert s.vel_ned_mps == pytest.approx((0.0, 2.0, 0.0), abs=0.1)
    assert abs(s.euler_rad[2]) < 0.02


def test_sqrt_controller_is_continuous_and_linear_near_zero():
    p, a = 1.0, 5.0
    joint = a / p**2
    assert sqrt_controller(joint, p, a) == pytest.approx(sqrt_controller(joint + 1e-9, p, a), abs=1e-6)
    assert sqrt_controller(0.1, p, a) == pytest.approx(0.1)
    assert sqrt_controller(-20.0, p, a) == pytest.approx(-math.sqrt(2 * a * (20.0 - joint / 2)))


def test_geodetic_round_trip_and_jsbsim_position_agree():
    o = GeoOrigin()
    ned = (123.4, -56.7, -8.9)
    assert o.to_ned(*o.to_geodetic(*ned)) == pytest.approx(ned, abs=1e-6)
    af = Airframe(o, (30.0, -20.0, 0.0))  # JSBSim places it by geodetic position; we read NED back
    assert af.state.pos_ned_m[:2] == pytest.approx((30.0, -20.0), abs=1e-3)
