"""flightlink: the onboard policy process of one UAV (docs/flightlink.md).

MAVLink to the autopilot (:mod:`flightlink.mavlink_session`), Zenoh to the fleet
(:mod:`flightlink.peers`), the bundle's ONNX actor (:mod:`flightlink.policy`) behind a safety
layer (:mod:`flightlink.safety`), setpoints streamed on their own thread
(:mod:`flightlink.setpoints`), decisions on the vehicle's clock (:mod:`flightlink.loop`).
Importing the package pulls in nothing heavy (no torch, no numba, no onnxruntime).
"""

from flightlink.errors import (
    BundleRefused,
    CommandDenied,
    FlightlinkConfigError,
    FlightlinkError,
    LinkLost,
    LinkTimeout,
    ModeTakenAway,
)

__all__ = [
    "BundleRefused",
    "CommandDenied",
    "FlightlinkConfigError",
    "FlightlinkError",
    "LinkLost",
    "LinkTimeout",
    "ModeTakenAway",
]
