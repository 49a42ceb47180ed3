"""flightlink configuration: frozen dataclasses, loaded from a fleet YAML file.

A fleet file holds the settings every vehicle shares at top level and per-vehicle overrides
under ``vehicles: {ID: {...}}`` (the MAVLink URL, the vehicle's local origin, its Zenoh
endpoints). Unknown keys and bad values raise :class:`FlightlinkConfigError` naming the
field (``safety.min_separation_u: must be a finite number``), so a typo never falls back to a default.

Lengths ending in ``_u`` are world units, ``_m`` metres, ``_s`` seconds of the *vehicle's*
clock unless a name says ``wall``.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from flightlink.errors import FlightlinkConfigError


@dataclass(frozen=True)
class LinkConfig:
    """The MAVLink session with the autopilot."""

    connect: str = "tcp:127.0.0.1:5760"
    """``tcp:HOST:PORT``, ``udpin:HOST:PORT`` or ``udpout:HOST:PORT`` (a serial port: through mavlink-router)."""
    autopilot: Literal["ardupilot", "px4"] = "ardupilot"
    """Which flight stack: selects the mode numbers and the arm/takeoff sequence."""
    system_id: int = 0
    """Our MAVLink system id; 0 means the autopilot's own id (a companion computer shares it)."""
    component_id: int = 191
    """Our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER)."""
    telemetry_rate_hz: float = 20.0
    """Rate requested for LOCAL_POSITION_NED (and the others we read) by MAV_CMD_SET_MESSAGE_INTERVAL."""
    heartbeat_timeout_wall_s: float = 15.0
    """Wall seconds to wait for the autopilot's first HEARTBEAT."""
    ready_timeout_s: float = 90.0
    """Vehicle seconds to wait for the EKF (estimator) to report a usable position (ArduCopter
    SITL from a wiped eeprom: about 43 s)."""
    origin_timeout_s: float = 10.0
    """With ``world_origin_geo``: vehicle seconds to wait for GPS_GLOBAL_ORIGIN once the
    estimator is ready (asked for with MAV_CMD_REQUEST_MESSAGE every 2 s)."""
    origin_max_offset_m: float = 50.0
    """With ``world_origin_geo``: an EKF origin farther than this from ``origin_enu_u`` is not
    believed (a wrong anchor or a bad GPS fix at boot): flightlink refuses to fly on it."""
    command_timeout_wall_s: float = 1.5
    """Wall seconds to wait for one COMMAND_ACK before resending."""
    command_retries: int = 4
    """Tries per command (resend on timeout, back off on a temporary refusal)."""
    takeoff_timeout_s: float = 60.0
    """Vehicle seconds for the climb to the takeoff altitude."""
    link_lost_wall_s: float = 3.0
    """No autopilot HEARTBEAT for this long (wall seconds) while flying: stop commanding."""
    telemetry_rerequest_wall_s: float = 2.0
    """While LOCAL_POSITION_NED is missing (HEARTBEAT still coming: someone may have switched
    the stream off), ask for it again at most this often, wall seconds."""
    clock_jump_s: float = 10.0
    """A ``time_boot_ms`` step forward by more than this beyond what the wall clock allows
    (vehicle seconds) is a clock jump: logged and counted, the decision schedule restarts
    from it (no skipped ticks counted). A step back is logged as an autopilot reboot."""
    signing_key: str | None = None
    """MAVLink 2 signing key file (64 hex digits, or a passphrase: its SHA-256); None: no signing."""
    allow_unsigned: bool = False
    """With a signing key: also accept unsigned messages (only for bench debugging)."""
    tlog: bool = True
    """Write the MAVLink telemetry log (``.tlog``, both directions) next to the decision log."""


@dataclass(frozen=True)
class SetpointConfig:
    """How moves become SET_POSITION_TARGET_LOCAL_NED messages."""

    mode: Literal["velocity", "position"] = "velocity"
    """``velocity``: type_mask 3527 (vx, vy, vz); ``position``: type_mask 3576 (x, y, z)."""
    rate_wall_hz: float = 20.0
    """Stream rate of the setpoint loop (wall clock; 10-20 Hz), repeating the last command."""
    velocity_valid_s: float = 1.5
    """A velocity setpoint is repeated for at most this long (vehicle seconds; three decision
    periods): if no decision replaces it, the stream sends zero velocity instead (hover)."""


@dataclass(frozen=True)
class SafetyConfig:
    """The safety layer between the policy and the setpoints. Every rule can be triggered on purpose."""

    fence_margin_u: float = 0.5
    """Geofence = the world box (walls, ground, ceiling) shrunk by this margin; the stopping point stays in it."""
    rangefinder_floor_max_u: float = 2.0
    """With a downward rangefinder, the fence's floor rises by how much closer its latest reading
    puts the surface below than the position estimate does, by at most this much
    (flightlink/ground.py). 0: off."""
    min_separation_u: float = 1.0
    """A move whose predicted track comes closer than this to a fresh peer, and closer than
    braking now would, slides past the peer or becomes hover."""
    close_separation_u: float = 0.6
    """The floor the separation rule holds even when a peer mirrors our move (both decide at
    once), and the whole limit for the big-box partner (UAV contact: twice the radius, 0.4 u)."""
    reaction_s: float = 0.65
    """Braking model, horizontal: a vehicle keeps its velocity this long after a new command
    (setpoint latency, the autopilot's jerk-limited velocity shaping) before it decelerates at
    ``brake_accel_u_per_s2``. Used by the geofence, keep-out and separation rules. The four
    braking defaults are ArduCopter 4.7's measured GUIDED stops (a stop from 0.5, 1 and 1.5 u/s
    took 0.39, 0.93 and 1.63 u: fitted by 0.63 s and 1.67 u/s^2, rounded to the safe side;
    docs/sim_bridge.md); ``link.autopilot: px4`` gets :data:`AUTOPILOT_BRAKING`'s."""
    brake_accel_u_per_s2: float = 1.6
    """Braking model, horizontal deceleration, u/s^2 (at 2 m/u)."""
    reaction_z_s: float = 0.2
    """Braking model, vertical: the reaction time, s (ArduCopter: 0.2 s)."""
    brake_accel_z_u_per_s2: float = 0.5
    """Braking model, vertical deceleration, u/s^2 (ArduCopter's WPNAV_ACCEL_Z, 1 m/s^2: a climb or
    descent at 0.5 and 0.75 u/s stopped within 0.33 and 0.65 u)."""
    position_wander_u_per_s: float = 0.0
    """How fast the autopilot's position may move beyond the velocity it reports, u/s (it holds
    its estimated velocity, so that motion is not braked): a vehicle within the keep-out margin
    grown by what it adds up to in ``reaction_s`` and one period backs away from the building,
    at least this much faster.
    ArduCopter: 0 (not seen); PX4: :data:`AUTOPILOT_BRAKING`."""
    max_speed_u_per_s: float = 1.5
    """Commanded speed limit."""
    max_accel_u_per_s2: float = 4.0
    """Limit on the change of the commanded velocity (slew), per second."""
    keepout_margin_u: float = 0.25
    """Keep-out clearance from the buildings of the known map: a move whose path to its stopping
    point comes closer than this to a building, and closer than braking now, becomes hover (or is
    shifted sideways). 0.25 u: a UAV (radius 0.2 u) still reaches a pad on the cell next to a
    building (its centre 0.5 u from the wall)."""
    decision_deadline_wall_ms: float = 50.0
    """A decision that takes longer than this (telemetry arrival to setpoint) is replaced by hover."""
    peer_timeout_s: float = 1.5
    """A peer's state older than this (vehicle seconds since it arrived) is absent."""
    world_timeout_s: float = 5.0
    """No world snapshot for this long (vehicle seconds): the world server is gone, hold position."""
    position_timeout_s: float = 2.0
    """No LOCAL_POSITION_NED for this long (vehicle seconds, from the wall clock and the
    vehicle clock's rate): blind, hold with a zero-velocity setpoint (never an old position)."""
    stale_wall_s: float = 10.0
    """Whatever the vehicle clock's rate says, a position, peer state or world snapshot older
    than this many wall seconds is stale (a backstop against a wrong rate estimate)."""
    max_peer_speed_u_per_s: float = 10.0
    """A peer state faster than this (u/s; 20 m/s at 2 m/u, beyond the airframes) is implausible: dropped."""
    world_margin_u: float = 5.0
    """Peer positions and world snapshot coordinates must lie within the world box grown by this, u."""
    on_exit: Literal["hold", "land"] = "hold"
    """On SIGINT/SIGTERM or when the episode ends for good: hold position or land."""


AUTOPILOT_BRAKING: dict[str, dict[str, float]] = {
    "px4": {
        "reaction_s": 0.6,
        "brake_accel_u_per_s2": 0.9,
        "reaction_z_s": 0.35,
        "brake_accel_z_u_per_s2": 2.0,
        "position_wander_u_per_s": 0.15,
    },
}
"""The response model of the autopilots whose response differs from :class:`SafetyConfig`'s
defaults (ArduCopter's): filled in by :func:`config_from_dict` where the fleet file sets none.

PX4 1.15.2 SIH, measured in the offboard velocity stops of a five-vehicle study
(``reports/fidelity/px4_stops.py``; docs/flightlink.md, "Braking model"): level, the 90th
percentile stops from 0.40, 0.59 and 0.79 u/s took 0.32, 0.46 and 0.81 u (fit 0.50 s, 0.88 u/s^2;
0.6 s, 0.9 u/s^2 covers each: 0.33, 0.55, 0.82 u); vertically 0.14, 0.20, 0.27 u from 0.42, 0.64,
0.83 u/s, in proportion to the speed (a lag of 0.32 s: 0.35 s, and 2 u/s^2 kept). The position moved 0.12 u
in a second beyond the reported velocity's integral (median; 90th percentile 0.25 u): 0.15 u/s
grows the margin a vehicle is backed out of to 0.415 u, short of the centre of a pad on the cell
next to a building (0.5 u from the wall), and keeps one hovering beside a wall clear of it at a
drift of 0.25 u/s (tests/flightlink/test_safety_px4.py)."""


@dataclass(frozen=True)
class ZenohConfig:
    """The Zenoh session. Peer mode with explicit endpoints; scouting off unless asked."""

    mode: Literal["peer", "client"] = "peer"
    """``peer``: connect to the listed peers directly; ``client``: through a router in ``connect``."""
    listen: tuple[str, ...] = ()
    """Endpoints this process listens on, e.g. ``tcp/127.0.0.1:7450``. With neither ``listen``
    nor ``connect`` given: vehicle i listens on tcp/127.0.0.1:(7450 + i) and connects to the
    other vehicles' ports and to the world server on tcp/127.0.0.1:7447 (one machine)."""
    connect: tuple[str, ...] = ()
    """Endpoints of the other vehicles, the world server or a router."""
    multicast_scouting: bool = False
    """Multicast scouting (off: it listens on every interface)."""
    user: str | None = None
    """User name for Zenoh user-password authentication."""
    password_file: str | None = None
    """File holding the password (kept out of the fleet file)."""
    password_dictionary_file: str | None = None
    """Listening side of user-password authentication: a file of ``user:password`` lines it accepts."""
    tls_root_ca: str | None = None
    """Mutual TLS (``tls/`` endpoints; all three or none): the fleet's CA certificate."""
    tls_certificate: str | None = None
    """Mutual TLS: this node's certificate, signed by that CA (shown listening and connecting)."""
    tls_private_key: str | None = None
    """Mutual TLS: this node's private key."""
    fleet_key: str | None = None
    """Payload signing: key file (64 hex digits or a passphrase, its SHA-256). With it, every
    VehicleState and WorldSnapshot sent is signed (HMAC-SHA256) and unsigned ones are dropped."""
    state_period_s: float = 0.1
    """Besides at each decision, the vehicle publishes its state (from its latest position
    sample) every this many vehicle seconds, so that its peers decide on a state this old at
    most rather than a whole decision period."""
    replay_window_wall_s: float = 5.0
    """A payload stamped (sender's wall clock, UTC) further than this from ours is dropped, as
    is one not newer than the last from the same sender (replay), wall seconds."""
    insecure: bool = False
    """Allow endpoints beyond loopback without transport authentication and a fleet key."""
    options: dict[str, Any] = field(default_factory=dict)
    """Any other Zenoh config entries, ``path: value`` (passed through with ``Config.insert_json5``)."""


@dataclass(frozen=True)
class FlightlinkConfig:
    """Everything one flightlink process needs besides the bundle."""

    vehicle_id: int = 0
    """Index of this vehicle in the fleet (its observation slot; sysid is usually ID + 1)."""
    fleet: str = "default"
    """Fleet name: the Zenoh key prefix ``uavlds/<fleet>/...``."""
    origin_enu_u: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """World ENU position (u) of the vehicle's LOCAL_NED origin (its EKF origin / home). With
    ``world_origin_geo`` only the expected one: the autopilot's GPS_GLOBAL_ORIGIN places it."""
    world_origin_geo: tuple[float, float, float] | None = None
    """Geodetic anchor (lat deg, lon deg, alt m AMSL) of the world's ENU origin, shared by the
    fleet. With it, the vehicle's LOCAL_NED origin is its EKF origin as the autopilot reports it
    (GPS_GLOBAL_ORIGIN), which GPS sets at boot some decimetres to metres from ``origin_enu_u``;
    None: ``origin_enu_u`` is taken as exact."""
    takeoff_alt_u: float = 3.0
    """Takeoff height above the local origin; the staging phase then flies to the spawn position."""
    log_dir: str = "runs/flightlink"
    """Where the decision log and the tlog go (one subfolder per run)."""
    bundle_key: str | None = None
    """Bundle key file (64 hex digits or a passphrase, as ``uavlds export --sign-key``): the
    bundle's manifest must carry a valid signature by this key, or flightlink refuses to start."""
    require_signed_bundle: bool = False
    """Refuse to start without ``bundle_key``: a fleet file can make signed bundles mandatory."""
    link: LinkConfig = field(default_factory=LinkConfig)
    setpoints: SetpointConfig = field(default_factory=SetpointConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    zenoh: ZenohConfig = field(default_factory=ZenohConfig)

    def __post_init__(self) -> None:
        _validate(self)


def parse_link_url(url: str) -> tuple[str, str, int]:
    """(scheme, host, port) of a ``link.connect`` URL; raises naming the field for any other form
    (checked with the config, before any socket or session opens)."""
    scheme, _, rest = url.partition(":")
    host, _, port = rest.rpartition(":")
    if (
        scheme not in ("tcp", "udpin", "udpout")
        or not host
        or not port.isdigit()
        or not 0 < int(port) < 65536
    ):
        raise FlightlinkConfigError(
            f"link.connect: {url!r} is not tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT, PORT 1-65535 "
            "(for a serial port, run mavlink-router or mavproxy on it and connect over UDP)"
        )
    return scheme, host, int(port)


def _validate(cfg: FlightlinkConfig) -> None:
    """Range checks that types alone do not catch; raise naming the field."""
    parse_link_url(cfg.link.connect)
    if cfg.vehicle_id < 0:
        raise FlightlinkConfigError(f"vehicle_id: must be >= 0, got {cfg.vehicle_id}")
    if not cfg.fleet or "/" in cfg.fleet or "*" in cfg.fleet:
        raise FlightlinkConfigError(f"fleet: must be a non-empty name without '/' or '*', got {cfg.fleet!r}")
    if cfg.require_signed_bundle and not cfg.bundle_key:
        raise FlightlinkConfigError("require_signed_bundle: set, but no bundle_key (--bundle-key FILE) given")
    positive = {
        "takeoff_alt_u": cfg.takeoff_alt_u,
        "link.telemetry_rate_hz": cfg.link.telemetry_rate_hz,
        "link.heartbeat_timeout_wall_s": cfg.link.heartbeat_timeout_wall_s,
        "link.ready_timeout_s": cfg.link.ready_timeout_s,
        "link.command_timeout_wall_s": cfg.link.command_timeout_wall_s,
        "link.origin_timeout_s": cfg.link.origin_timeout_s,
        "link.origin_max_offset_m": cfg.link.origin_max_offset_m,
        "link.takeoff_timeout_s": cfg.link.takeoff_timeout_s,
        "link.link_lost_wall_s": cfg.link.link_lost_wall_s,
        "link.command_retries": cfg.link.command_retries,
        "safety.max_speed_u_per_s": cfg.safety.max_speed_u_per_s,
        "safety.max_accel_u_per_s2": cfg.safety.max_accel_u_per_s2,
        "safety.brake_accel_u_per_s2": cfg.safety.brake_accel_u_per_s2,
        "safety.brake_accel_z_u_per_s2": cfg.safety.brake_accel_z_u_per_s2,
        "safety.decision_deadline_wall_ms": cfg.safety.decision_deadline_wall_ms,
        "safety.peer_timeout_s": cfg.safety.peer_timeout_s,
        "safety.world_timeout_s": cfg.safety.world_timeout_s,
        "safety.position_timeout_s": cfg.safety.position_timeout_s,
        "safety.stale_wall_s": cfg.safety.stale_wall_s,
        "safety.max_peer_speed_u_per_s": cfg.safety.max_peer_speed_u_per_s,
        "setpoints.velocity_valid_s": cfg.setpoints.velocity_valid_s,
        "link.telemetry_rerequest_wall_s": cfg.link.telemetry_rerequest_wall_s,
        "link.clock_jump_s": cfg.link.clock_jump_s,
        "zenoh.replay_window_wall_s": cfg.zenoh.replay_window_wall_s,
        "zenoh.state_period_s": cfg.zenoh.state_period_s,
    }
    for name, value in positive.items():
        if not value > 0:
            raise FlightlinkConfigError(f"{name}: must be positive, got {value!r}")
    for name in (
        "fence_margin_u",
        "rangefinder_floor_max_u",
        "min_separation_u",
        "close_separation_u",
        "keepout_margin_u",
        "reaction_s",
        "reaction_z_s",
        "position_wander_u_per_s",
        "world_margin_u",
    ):
        if getattr(cfg.safety, name) < 0:
            raise FlightlinkConfigError(f"safety.{name}: must be >= 0, got {getattr(cfg.safety, name)!r}")
    if not 10.0 <= cfg.setpoints.rate_wall_hz <= 50.0:
        raise FlightlinkConfigError(
            f"setpoints.rate_wall_hz: must be within 10-50 Hz (autopilots time out below ~2 Hz), "
            f"got {cfg.setpoints.rate_wall_hz}"
        )
    geo = cfg.world_origin_geo
    if geo is not None and not (abs(geo[0]) <= 90.0 and abs(geo[1]) <= 180.0):
        raise FlightlinkConfigError(f"world_origin_geo: latitude/longitude out of range, got {list(geo)}")
    if not 1 <= cfg.link.component_id <= 255 or not 0 <= cfg.link.system_id <= 255:
        raise FlightlinkConfigError("link.system_id/link.component_id: must fit MAVLink ids (0-255, 1-255)")


# ---------------------------------------------------------------------------------------------
# From plain mappings (YAML) to the dataclasses, naming the field on every error
# ---------------------------------------------------------------------------------------------


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check ``value`` against the type ``hint`` (the few kinds used above); convert lists to tuples."""
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, where + ".")
    if origin is Literal:
        if value not in typing.get_args(hint):
            raise FlightlinkConfigError(
                f"{where}: must be one of {list(typing.get_args(hint))}, got {value!r}"
            )
        return value
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(hint)
        if value is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return _coerce(value, inner, where)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise FlightlinkConfigError(f"{where}: must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise FlightlinkConfigError(f"{where}: must hold {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin is dict:
        if not isinstance(value, dict):
            raise FlightlinkConfigError(f"{where}: must be a mapping, got {value!r}")
        return dict(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise FlightlinkConfigError(f"{where}: must be a finite number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise FlightlinkConfigError(f"{where}: must be an integer, got {value!r}")
        return value
    if hint in (bool, str):
        if not isinstance(value, hint):
            raise FlightlinkConfigError(f"{where}: must be a {hint.__name__}, got {value!r}")
        return value
    raise AssertionError(f"unhandled config type {hint!r} at {where}")  # pragma: no cover


def _build(cls: type, data: Any, where: str = "") -> Any:
    if not isinstance(data, dict):
        raise FlightlinkConfigError(f"{where.rstrip('.') or 'config'}: must be a mapping, got {data!r}")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise FlightlinkConfigError(f"{where}{unknown[0]}: unknown field (known: {', '.join(names)})")
    kwargs = {k: _coerce(v, hints[k], f"{where}{k}") for k, v in data.items()}
    return cls(**kwargs)


def config_from_dict(data: dict[str, Any]) -> FlightlinkConfig:
    """A validated config from a plain mapping (one vehicle's settings, no ``vehicles:`` section);
    the braking model of ``link.autopilot`` (:data:`AUTOPILOT_BRAKING`) where ``safety`` sets none."""
    link, safety = data.get("link"), data.get("safety", {})
    autopilot = link.get("autopilot") if isinstance(link, dict) else None
    if autopilot in AUTOPILOT_BRAKING and isinstance(safety, dict):
        data = {**data, "safety": {**AUTOPILOT_BRAKING[autopilot], **safety}}
    return _build(FlightlinkConfig, data)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Deep merge of mappings: ``over`` wins; nested sections merge key by key."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict) and key != "options":
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def load_fleet_config(
    path: str | Path | None, vehicle_id: int, overrides: dict[str, Any]
) -> FlightlinkConfig:
    """This vehicle's config: fleet file top level, then ``vehicles: {ID: ...}``, then ``overrides``.

    ``overrides`` are nested mappings from the command line (e.g. ``{"link": {"connect": URL}}``).
    """
    import yaml

    data: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        try:
            data = yaml.safe_load(path.read_text()) or {}
        except OSError as exc:
            raise FlightlinkConfigError(f"{path}: cannot read fleet config ({exc.strerror})") from None
        except yaml.YAMLError as exc:
            raise FlightlinkConfigError(f"{path}: not valid YAML ({exc})") from None
        if not isinstance(data, dict):
            raise FlightlinkConfigError(f"{path}: must hold a mapping at top level")
    vehicles = data.pop("vehicles", None) or {}
    if not isinstance(vehicles, dict):
        raise FlightlinkConfigError(f"{path}: vehicles: must map vehicle ids to settings")
    own = vehicles.get(vehicle_id, vehicles.get(str(vehicle_id), {})) or {}
    merged = _merge(_merge(data, own), {**overrides, "vehicle_id": vehicle_id})
    try:
        return config_from_dict(merged)
    except FlightlinkConfigError as exc:
        raise FlightlinkConfigError(f"{path}: {exc}" if path else str(exc)) from None


def config_to_dict(cfg: FlightlinkConfig) -> dict[str, Any]:
    """Plain JSON-safe mapping of every field (written into the decision log's header)."""
    return dataclasses.asdict(cfg)
