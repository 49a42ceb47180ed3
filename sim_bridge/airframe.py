"""JSBSim multirotor airframe and its cascaded controller.

The airframe is ``models/aircraft/uavlds_quad`` (written for this project; JSBSim's shipped
``F450`` is an ALPHA model whose sensor systems are missing, that loads with "incompatible
config" warnings and drives its rotors through JSBSim's propeller models). Ours: an X
quadrotor of the F450 class, 1.5 kg, Ixx = Iyy = 0.019, Izz = 0.0252 kg m^2, four rotors as
property-driven external forces (T = 7.5 N * s^2 each, thrust-to-weight 2.04, 25 ms motor lag,
reaction torque 0.016 m * T), quadratic drag on airspeed (so JSBSim's wind acts on it), four
skids on the ground. Physics at 250 Hz.

The controller is ArduPilot Copter's cascade, with ArduPilot's default gains where they have
a physical meaning here:

    position --(sqrt controller, PSC_POSXY_P 1, PSC_POSZ_P 1)--> velocity
    velocity --(ramped in at 5 m/s^2; PI, P 3 / I 0.5, PSC_VELZ_P 5)--> acceleration (NED)
    acceleration --> lean angles (ANGLE_MAX 30 deg) + collective thrust
    attitude --(ATC_ANG_*_P 4.5 / yaw 4.5, plus rate feed-forward)--> body rates
    body rates --(P, in the model's XML, at the physics rate)--> rotor thrusts (mix) --> ESCs

The outer loops run in Python at ``control_hz`` (50 Hz); the rate loop and the mix run inside
JSBSim's flight-control system at the physics rate (C++, so that 5 vehicles can run well
over 20x real time on one core). Frames: NED for positions and velocities, body FRD, SI units.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("JSBSIM_DEBUG", "0")  # no start-up banner on stdout
import jsbsim  # noqa: E402

from uavlds.geodesy import GeoOrigin

log = logging.getLogger(__name__)

MODELS_DIR = Path(__file__).parent / "models"
MODEL_NAME = "uavlds_quad"
G = 9.80665
FT = 0.3048
MASS_KG = 1.5
INERTIA_KG_M2 = (0.019, 0.019, 0.0252)
ARM_XY_M = 0.159
"""Motor offset along body x and y (0.225 m from the centre: a 450 mm frame)."""
ROTOR_MAX_THRUST_N = 7.5
ROTOR_TORQUE_COEFF_M = 0.016
SKID_HEIGHT_M = 0.12
"""Height of the centre of gravity above the skids."""
SKID_STATIC_COMPRESSION_M = MASS_KG * G / (4 * 1500.0)
"""How far the four skid springs (1500 N/m each, see the model) give under the vehicle's weight."""


@dataclass(frozen=True)
class ControllerGains:
    """Cascade gains (ArduPilot parameter names in the docstrings)."""

    pos_xy_p: float = 1.0
    """PSC_POSXY_P: 1/s."""
    pos_z_p: float = 1.0
    """PSC_POSZ_P: 1/s."""
    vel_xy_p: float = 3.0
    """Like PSC_VELXY_P (ArduPilot 2.0), raised to 3 to make up for the missing jerk-limited shaping."""
    vel_xy_i: float = 0.5
    """PSC_VELXY_I: 1/s^2."""
    vel_z_p: float = 5.0
    """PSC_VELZ_P: 1/s."""
    vel_z_i: float = 2.0
    """Integral on the vertical velocity error (ArduPilot integrates in its PSC_ACCZ loop)."""
    ang_p: float = 4.5
    """ATC_ANG_RLL_P / ATC_ANG_PIT_P: 1/s."""
    yaw_p: float = 4.5
    """ATC_ANG_YAW_P: 1/s."""
    rate_rp: float = 25.0
    """Rate-loop bandwidth roll/pitch, 1/s (angular acceleration per rad/s of rate error)."""
    rate_yaw: float = 5.0
    """Rate-loop bandwidth yaw, 1/s."""
    accel_shape_mss: float = 5.0
    """How fast a commanded velocity is ramped in (ArduPilot shapes it with PSC_ACC_XY / jerk limits)."""
    accel_xy_max_mss: float = 5.0
    """Horizontal acceleration limit of the position loop (WPNAV_ACCEL 250 cm/s^2 .. PSC_ACC_XY)."""
    speed_xy_max_mps: float = 5.0
    """WPNAV_SPEED 500 cm/s (horizontal speed limit when flying to a position)."""
    speed_up_mps: float = 2.5
    """WPNAV_SPEED_UP 250 cm/s."""
    speed_down_mps: float = 1.5
    """WPNAV_SPEED_DN 150 cm/s."""
    angle_max_rad: float = math.radians(30.0)
    """ANGLE_MAX 3000 cdeg."""
    yaw_rate_max_rps: float = math.radians(90.0)
    rate_ff_max_rps: float = 3.0
    """Limit of the attitude target's rate fed forward to the rate loop."""
    """ATC_RATE_Y_MAX-ish yaw slew."""


@dataclass
class AirframeState:
    """True state of one airframe (NED, SI). Read once per control tick."""

    pos_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    euler_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """roll, pitch, yaw (yaw in [-pi, pi))."""
    rates_rps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Body rates p, q, r (FRD)."""
    accel_body_mss: tuple[float, float, float] = (0.0, 0.0, -G)
    """Specific force at the CG in body FRD (what an accelerometer reads; -g on z at rest)."""
    height_agl_m: float = 0.0
    """Height of the centre of gravity above the ground."""


class Airframe:
    """One JSBSim quadrotor. ``step()`` advances one physics step of ``dt_s``.

    ``start_ned_m`` is where it stands on the ground (its down coordinate is ignored: the
    skids rest on the ground at the origin's elevation).
    """

    def __init__(
        self,
        origin: GeoOrigin,
        start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        yaw_rad: float = 0.0,
        physics_hz: float = 250.0,
    ) -> None:
        self.origin = origin
        self.dt_s = 1.0 / physics_hz
        fdm = jsbsim.FGFDMExec(str(MODELS_DIR), None)
        fdm.set_debug_level(0)
        fdm.disable_output()  # our model declares no <output>; never write CSV or open sockets
        if not fdm.load_model(MODEL_NAME):
            raise RuntimeError(f"JSBSim could not load {MODELS_DIR / 'aircraft' / MODEL_NAME}")
        fdm.set_dt(self.dt_s)
        lat, lon, _ = origin.to_geodetic(start_ned_m[0], start_ned_m[1], 0.0)
        fdm["ic/lat-geod-deg"] = lat
        fdm["ic/long-gc-deg"] = lon
        fdm["ic/terrain-elevation-ft"] = origin.alt_m / FT
        fdm["ic/h-agl-ft"] = (SKID_HEIGHT_M - SKID_STATIC_COMPRESSION_M) / FT  # resting on its skids
        fdm["ic/psi-true-deg"] = math.degrees(yaw_rad)
        if not fdm.run_ic():
            raise RuntimeError("JSBSim run_ic failed")
        self.fdm = fdm
        self._m_lat, self._m_lon = origin.radii_m()
        self._lat0 = math.radians(origin.lat_deg)
        self._lon0 = math.radians(origin.lon_deg)
        pm = fdm.get_property_manager()
        node = pm.get_node
        self._in = {
            name: node(prop, True)
            for name, prop in (
                ("p", "fcs/rate-cmd-p-rps"),
                ("q", "fcs/rate-cmd-q-rps"),
                ("r", "fcs/rate-cmd-r-rps"),
                ("thrust", "fcs/thrust-cmd-n"),
                ("engage", "fcs/mix-engage"),
                ("wind_n", "atmosphere/wind-north-fps"),
                ("wind_e", "atmosphere/wind-east-fps"),
                ("wind_d", "atmosphere/wind-down-fps"),
            )
        }
        self._esc = [node(f"fcs/esc-cmd[{i}]", False) for i in range(4)]
        out = (
            "position/lat-geod-rad",
            "position/long-gc-rad",
            "position/h-sl-meters",
            "velocities/v-north-fps",
            "velocities/v-east-fps",
            "velocities/v-down-fps",
            "attitude/phi-rad",
            "attitude/theta-rad",
            "attitude/psi-rad",
            "velocities/p-rad_sec",
            "velocities/q-rad_sec",
            "velocities/r-rad_sec",
            "accelerations/a-pilot-x-ft_sec2",
            "accelerations/a-pilot-y-ft_sec2",
            "accelerations/a-pilot-z-ft_sec2",
            "position/h-agl-ft",
        )
        self._out = [node(p, False) for p in out]
        if any(n is None for n in self._out + self._esc):
            raise RuntimeError("the JSBSim model lacks a property the airframe reads")
        mix = {
            "fcs/mix-roll-n-per-rps": INERTIA_KG_M2[0] / (4 * ARM_XY_M),
            "fcs/mix-pitch-n-per-rps": INERTIA_KG_M2[1] / (4 * ARM_XY_M),
            "fcs/mix-yaw-n-per-rps": INERTIA_KG_M2[2] / (4 * ROTOR_TORQUE_COEFF_M),
        }
        self._mix_base = mix
        self.set_rate_bandwidth(ControllerGains().rate_rp, ControllerGains().rate_yaw)
        self.state = AirframeState()
        self.read()

    def set_rate_bandwidth(self, rate_rp: float, rate_yaw: float) -> None:
        """Rate-loop gains (1/s) -> the mix's newtons per rad/s of rate error."""
        fdm = self.fdm
        fdm["fcs/mix-roll-n-per-rps"] = self._mix_base["fcs/mix-roll-n-per-rps"] * rate_rp
        fdm["fcs/mix-pitch-n-per-rps"] = self._mix_base["fcs/mix-pitch-n-per-rps"] * rate_rp
        fdm["fcs/mix-yaw-n-per-rps"] = self._mix_base["fcs/mix-yaw-n-per-rps"] * rate_yaw

    def step(self) -> None:
        """One physics step."""
        self.fdm.run()

    def command_rates(self, p: float, q: float, r: float, thrust_n: float) -> None:
        """Body-rate targets (rad/s, FRD) and collective thrust (N) for the rate loop + mix."""
        i = self._in
        i["engage"].set_double_value(1.0)
        i["p"].set_double_value(p)
        i["q"].set_double_value(q)
        i["r"].set_double_value(r)
        i["thrust"].set_double_value(thrust_n)

    def command_escs(self, escs: tuple[float, ...] | list[float]) -> None:
        """Drive the four ESCs directly (0..1, ArduPilot motor order), bypassing the mix."""
        self._in["engage"].set_double_value(0.0)
        for node, c in zip(self._esc, escs):
            node.set_double_value(min(1.0, max(0.0, c)))

    def set_wind(self, wind_ned_mps: tuple[float, float, float]) -> None:
        """Steady wind (the air's velocity, NED m/s)."""
        for key, v in zip(("wind_n", "wind_e", "wind_d"), wind_ned_mps):
            self._in[key].set_double_value(v / FT)

    def read(self) -> AirframeState:
        """Refresh and return :attr:`state` from JSBSim."""
        v = [n.get_double_value() for n in self._out]
        s = self.state
        s.pos_ned_m = (
            (v[0] - self._lat0) * self._m_lat,
            (v[1] - self._lon0) * self._m_lon,
            self.origin.alt_m - v[2],
        )
        s.vel_ned_mps = (v[3] * FT, v[4] * FT, v[5] * FT)
        yaw = v[8] if v[8] < math.pi else v[8] - 2 * math.pi
        s.euler_rad = (v[6], v[7], yaw)
        s.rates_rps = (v[9], v[10], v[11])
        s.accel_body_mss = (v[12] * FT, v[13] * FT, v[14] * FT)
        s.height_agl_m = v[15] * FT
        return s


def sqrt_controller(error: float, p: float, accel_max: float) -> float:
    """ArduPilot's sqrt controller: linear ``p * error`` near zero, ``sqrt(2 a |e|)``-shaped beyond.

    Gives the velocity that brakes to the target at ``accel_max``; continuous at the joint.
    """
    linear = accel_max / (p * p)
    if abs(error) <= linear:
        return p * error
    return math.copysign(math.sqrt(2.0 * accel_max * (abs(error) - 0.5 * linear)), error)


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass
class Setpoint:
    """What the controller tracks this tick. None parts are not controlled (see Controller)."""

    pos_ned_m: tuple[float, float, float] | None = None
    vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Velocity (feed-forward when a position is given)."""
    accel_ned_mss: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float | None = None
    yaw_rate_rps: float = 0.0
    speed_xy_max_mps: float | None = None
    """Override of the horizontal speed limit (None: the gains' WPNAV_SPEED)."""
    speed_up_mps: float | None = None
    """Override of the climb speed limit (None: the gains' WPNAV_SPEED_UP)."""
    speed_down_mps: float | None = None
    """Override of the descent speed limit (None: the gains' WPNAV_SPEED_DN)."""


@dataclass
class Controller:
    """Position -> velocity -> attitude -> rate targets for one airframe, run at ``control_hz``.

    ``update`` takes the airframe's true state (the bridge has no estimator: ArduPilot's EKF is
    modelled as perfect) and a :class:`Setpoint`, and commands the airframe's rate loop.
    ``thrust_scale`` 0 idles the motors (disarmed or spooled down).
    """

    gains: ControllerGains = field(default_factory=ControllerGains)
    mass_kg: float = MASS_KG
    _vel_i: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    _vel_ff: list[float] | None = None
    _yaw_target: float | None = None
    _att_target: tuple[float, float] | None = None

    def reset(self, yaw_rad: float, vel_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        """Forget integrators; hold ``yaw_rad``; the shaped velocity target starts at ``vel_ned_mps``."""
        self._vel_i = [0.0, 0.0, 0.0]
        self._vel_ff = list(vel_ned_mps)
        self._yaw_target = yaw_rad
        self._att_target = None

    def _shape(self, target: tuple[float, float, float], dt_s: float) -> tuple[list[float], list[float]]:
        """Velocity target moved toward ``target`` at WPNAV_ACCEL (ArduPilot's input shaping).

        Returns the shaped velocity and its rate of change (the acceleration feed-forward).
        """
        if self._vel_ff is None:
            self._vel_ff = [0.0, 0.0, 0.0]
        a_max = self.gains.accel_shape_mss
        dv = [t - v for t, v in zip(target, self._vel_ff)]
        norm = math.sqrt(sum(d * d for d in dv))
        if norm > a_max * dt_s:
            dv = [d * a_max * dt_s / norm for d in dv]
        self._vel_ff = [v + d for v, d in zip(self._vel_ff, dv)]
        return self._vel_ff, [d / dt_s for d in dv]

    def update(self, airframe: Airframe, sp: Setpoint, dt_s: float) -> tuple[float, float, float]:
        """One control tick; returns the commanded acceleration (NED m/s^2) for telemetry/tests."""
        g = self.gains
        s = airframe.state
        pn, pe, pd = s.pos_ned_m
        vn, ve, vd = s.vel_ned_mps
        roll, pitch, yaw = s.euler_rad
        (tvn, tve, tvd), (afn, afe, afd) = self._shape(sp.vel_ned_mps, dt_s)
        afn, afe, afd = afn + sp.accel_ned_mss[0], afe + sp.accel_ned_mss[1], afd + sp.accel_ned_mss[2]
        if sp.pos_ned_m is not None:
            en, ee, ed = sp.pos_ned_m[0] - pn, sp.pos_ned_m[1] - pe, sp.pos_ned_m[2] - pd
            dist = math.hypot(en, ee)
            if dist > 1e-9:
                v = sqrt_controller(dist, g.pos_xy_p, g.accel_xy_max_mss)
                tvn += v * en / dist
                tve += v * ee / dist
            tvd += sqrt_controller(ed, g.pos_z_p, 2.5)
        vmax = sp.speed_xy_max_mps or g.speed_xy_max_mps
        speed = math.hypot(tvn, tve)
        if speed > vmax:
            tvn, tve = tvn * vmax / speed, tve * vmax / speed
        tvd = min(sp.speed_down_mps or g.speed_down_mps, max(-(sp.speed_up_mps or g.speed_up_mps), tvd))
        # velocity PI -> acceleration
        errs = (tvn - vn, tve - ve, tvd - vd)
        ki = (g.vel_xy_i, g.vel_xy_i, g.vel_z_i)
        for k in range(3):
            self._vel_i[k] = min(3.0, max(-3.0, self._vel_i[k] + ki[k] * errs[k] * dt_s))
        an = g.vel_xy_p * errs[0] + self._vel_i[0] + afn
        ae = g.vel_xy_p * errs[1] + self._vel_i[1] + afe
        ad = g.vel_z_p * errs[2] + self._vel_i[2] + afd
        a_xy_max = G * math.tan(g.angle_max_rad)
        a_xy = math.hypot(an, ae)
        if a_xy > a_xy_max:
            an, ae = an * a_xy_max / a_xy, ae * a_xy_max / a_xy
        ad = min(0.8 * G, max(-G, ad))
        # acceleration -> lean angles + thrust (yaw-rotated into the heading frame)
        cy, sy = math.cos(yaw), math.sin(yaw)
        a_fwd = cy * an + sy * ae
        a_right = -sy * an + cy * ae
        lift = G - ad
        pitch_t = math.atan2(-a_fwd, lift)
        roll_t = math.atan2(a_right * math.cos(pitch_t), lift)
        thrust = self.mass_kg * lift / max(0.5, math.cos(roll_t) * math.cos(pitch_t))
        # yaw target
        if sp.yaw_rad is not None:
            self._yaw_target = sp.yaw_rad
        elif self._yaw_target is None:
            self._yaw_target = yaw
        if sp.yaw_rate_rps:
            self._yaw_target = wrap_pi(self._yaw_target + sp.yaw_rate_rps * dt_s)
        yaw_rate_t = max(
            -g.yaw_rate_max_rps,
            min(g.yaw_rate_max_rps, g.yaw_p * wrap_pi(self._yaw_target - yaw)),
        )
        # attitude P plus the target's own rate (ArduPilot's ATC_RATE_FF_ENAB) -> Euler rates -> body rates
        prev = self._att_target or (roll_t, pitch_t)
        self._att_target = (roll_t, pitch_t)
        ff_max = g.rate_ff_max_rps
        droll = g.ang_p * (roll_t - roll) + max(-ff_max, min(ff_max, (roll_t - prev[0]) / dt_s))
        dpitch = g.ang_p * (pitch_t - pitch) + max(-ff_max, min(ff_max, (pitch_t - prev[1]) / dt_s))
        sr, cr = math.sin(roll), math.cos(roll)
        sp_, cp = math.sin(pitch), math.cos(pitch)
        p = droll - sp_ * yaw_rate_t
        q = cr * dpitch + sr * cp * yaw_rate_t
        r = -sr * dpitch + cr * cp * yaw_rate_t
        airframe.command_rates(p, q, r, thrust)
        return an, ae, ad
