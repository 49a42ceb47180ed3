"""Exceptions of flightlink: one base, one class per way a flight can fail to start or go on.

``user_error = True`` marks a mistake the user can fix (a bad path, a wrong bundle, an
unreachable autopilot); the ``flightlink`` CLI prints those as one line, without a traceback.
"""

from __future__ import annotations


class FlightlinkError(Exception):
    """Base of every flightlink error."""

    user_error = True


class LinkTimeout(FlightlinkError):
    """The autopilot did not answer (heartbeat, telemetry, ACK) within the deadline."""


class LinkLost(FlightlinkError):
    """The autopilot's heartbeat stopped while flying; flightlink stopped commanding."""

    user_error = False


class ModeTakenAway(FlightlinkError):
    """The autopilot left the guided/offboard mode (a pilot took over); flightlink stopped commanding."""

    user_error = False


class CommandDenied(FlightlinkError):
    """The autopilot refused a command: names the MAV_CMD, the MAV_RESULT and its STATUSTEXT."""

    def __init__(self, command: str, result: str, statustext: str = "") -> None:
        self.command, self.result, self.statustext = command, result, statustext
        why = f" (autopilot says: {statustext})" if statustext else ""
        super().__init__(f"{command} refused with {result}{why}")


class BundleRefused(FlightlinkError):
    """The policy bundle does not fit this process (layout, agent count, world config)."""


class FlightlinkConfigError(FlightlinkError):
    """A flightlink config file or option is invalid; the message names the field."""


class OriginRefused(FlightlinkError):
    """The autopilot's EKF origin (GPS_GLOBAL_ORIGIN) is too far from where the fleet file puts it."""
