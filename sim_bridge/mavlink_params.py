"""ArduCopter 4.7 parameters of a simulated vehicle: names, defaults and documented ranges.

Only the parameters the emulation acts on (docs/sim_bridge.md, "Parameters"); each has the
@Range of ArduCopter's parameter documentation, and a PARAM_SET or ``--param`` outside it is
refused.
"""

from __future__ import annotations

import math


def default_params(index: int) -> dict[str, float]:
    """Parameter defaults of instance ``index`` (ArduCopter 4.7 names and defaults)."""
    return {
        "SYSID_THISMAV": float(index + 1),
        "GUID_TIMEOUT": 3.0,
        "DISARM_DELAY": 10.0,
        "FENCE_ENABLE": 0.0,
        "FENCE_TYPE": 7.0,
        "FENCE_ACTION": 1.0,
        "FENCE_ALT_MAX": 100.0,
        "FENCE_RADIUS": 300.0,
        "FENCE_MARGIN": 2.0,
        "WPNAV_SPEED": 500.0,
        "WPNAV_SPEED_UP": 250.0,
        "WPNAV_SPEED_DN": 150.0,
        "WPNAV_RADIUS": 200.0,
        "RTL_ALT": 1500.0,
        "LAND_SPEED": 50.0,
        "ANGLE_MAX": 3000.0,
        "ARMING_CHECK": 1.0,
    }


INT_PARAMS = {"SYSID_THISMAV", "DISARM_DELAY", "FENCE_ENABLE", "FENCE_TYPE", "FENCE_ACTION", "ARMING_CHECK"}

PARAM_RANGES: dict[str, tuple[float, float]] = {
    "SYSID_THISMAV": (1, 255),
    "GUID_TIMEOUT": (0.1, 5.0),  # s
    "DISARM_DELAY": (0, 127),  # s
    "FENCE_ENABLE": (0, 1),
    "FENCE_TYPE": (0, 15),  # bitmask: altitude, circle, polygon, minimum altitude
    "FENCE_ACTION": (0, 7),
    "FENCE_ALT_MAX": (10, 1000),  # m
    "FENCE_RADIUS": (30, 10000),  # m
    "FENCE_MARGIN": (1, 10),  # m
    "WPNAV_SPEED": (10, 2000),  # cm/s
    "WPNAV_SPEED_UP": (10, 1000),  # cm/s
    "WPNAV_SPEED_DN": (10, 500),  # cm/s
    "WPNAV_RADIUS": (5, 1000),  # cm: a mission waypoint is reached within it
    "RTL_ALT": (30, 300000),  # cm
    "LAND_SPEED": (30, 200),  # cm/s
    "ANGLE_MAX": (1000, 8000),  # cdeg
    "ARMING_CHECK": (0, (1 << 24) - 1),  # bitmask
}
"""Each parameter's @Range in ArduCopter's parameter documentation: a PARAM_SET outside is refused."""


def param_refusal(name: str, value: float) -> str:
    """Why ``value`` cannot be set for parameter ``name`` ('' if it can)."""
    lo, hi = PARAM_RANGES[name]
    if not math.isfinite(value) or not lo <= value <= hi:
        return f"{name} {value:g} outside {lo:g}..{hi:g}"
    return ""


class ParamError(ValueError):
    """A parameter given at start-up (``--param``) is unknown or out of range."""

    user_error = True
