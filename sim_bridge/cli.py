"""The ``sim-bridge`` command line: simulated vehicles, SITL launchers, the world server, benchmarks.

Subcommands come from modules listed in ``_MODULES``; each defines
``register(sub: argparse._SubParsersAction)`` that adds its parser(s) and keeps heavy imports
inside its handlers (so ``sim-bridge --help`` stays fast). A module that is not there yet is
skipped, so another package's command (``sim-bridge eval``) plugs in by adding a module name.
A handler gets the parsed namespace and returns an exit code; user errors (exceptions with
``user_error = True``) print one line and exit 2 (:func:`uavlds.cli.run`).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import signal
import sys

from uavlds.cli import UserError, run
from uavlds.zenoh_net import add_security_arguments

_MODULES = ("sim_bridge.eval",)
"""Other modules that add subcommands (this one adds ``vehicles``, ``sitl``, ``world``, ``bench``)."""


def parse_vec3(text: str) -> tuple[float, float, float]:
    """'N,E,D' -> three floats (argparse type)."""
    try:
        parts = tuple(float(p) for p in text.split(","))
    except ValueError:
        parts = ()
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three comma-separated numbers N,E,D, got {text!r}")
    return parts  # type: ignore[return-value]


def parse_param(text: str) -> tuple[str, float]:
    """'NAME=VALUE' -> (NAME, float) for a known vehicle parameter (argparse type)."""
    from sim_bridge.mavlink_vehicle import default_params

    name, _, value = text.partition("=")
    known = default_params(0)
    if name == "SYSID_THISMAV":
        raise argparse.ArgumentTypeError("SYSID_THISMAV is i + 1 for vehicle i; it cannot be set for all")
    if name not in known:
        raise argparse.ArgumentTypeError(f"unknown parameter {name!r} (known: {', '.join(sorted(known))})")
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: value must be a number, got {value!r}") from None


def parse_speedup(text: str) -> float:
    """A positive factor, or 0 / 'max' for as fast as possible."""
    if text.lower() in ("max", "0", "inf"):
        return 0.0
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if value <= 0:
        raise argparse.ArgumentTypeError(f"--speedup: a positive number or 'max', got {text!r}")
    return value


def add_fleet_arguments(p: argparse.ArgumentParser, n_help: str | None = None) -> None:
    """Options shared by every command that runs JSBSim vehicles; with ``n_help``, ``--n`` has
    that help and no default (the world server: the world's n_uavs)."""
    if n_help is None:
        p.add_argument("--n", type=int, default=5, help="number of vehicles (default 5)")
    else:
        p.add_argument("--n", type=int, default=None, help=n_help)
    p.add_argument(
        "--speedup",
        type=parse_speedup,
        default=1.0,
        help="vehicle seconds per wall second; 'max' or 0 = as fast as possible (default 1)",
    )
    p.add_argument("--world", metavar="FILE", help="world config YAML (uavlds); default: built-in defaults")
    p.add_argument(
        "--seed", type=int, default=0, help="world seed: buildings of the first episode (default 0)"
    )
    p.add_argument(
        "--base-port", type=int, default=5760, help="vehicle i listens on TCP BASE + 10 i (default 5760)"
    )
    p.add_argument(
        "--bind", default="127.0.0.1", help="address the MAVLink ports listen on (default 127.0.0.1)"
    )
    p.add_argument(
        "--signing-key",
        metavar="FILE",
        help="MAVLink 2 signing: 64 hex digits or a passphrase (SHA-256'd); unsigned input is dropped",
    )
    p.add_argument(
        "--wind", type=parse_vec3, default=(0.0, 0.0, 0.0), metavar="N,E,D", help="steady wind, m/s"
    )
    p.add_argument("--gust", type=float, default=0.0, metavar="STD", help="gust standard deviation, m/s")
    p.add_argument(
        "--noise-pos",
        type=float,
        default=0.0,
        metavar="STD",
        help="GPS-like noise on reported positions, m (Gauss-Markov, 2 s); control uses the truth",
    )
    p.add_argument(
        "--noise-vel", type=float, default=0.0, metavar="STD", help="noise on reported velocities, m/s"
    )
    p.add_argument(
        "--param",
        action="append",
        default=[],
        type=parse_param,
        metavar="NAME=VALUE",
        help="set a vehicle parameter on every vehicle, e.g. WPNAV_SPEED_DN=200 (repeatable)",
    )
    p.add_argument(
        "--ekf-ready-s",
        type=float,
        default=5.0,
        help="vehicle seconds until the EKF has a position and arming is allowed (default 5)",
    )


def fleet_from_args(args: argparse.Namespace, buildings=None, world=None):  # noqa: ANN201 - heavy types imported late
    """Build a :class:`sim_bridge.vehicles.Fleet` from :func:`add_fleet_arguments`' options
    (``world``: the WorldConfig to fly in, default ``--world``'s)."""
    from sim_bridge.mavlink_vehicle import SensorNoise, load_signing_key
    from sim_bridge.vehicles import Fleet, FleetConfig, Wind
    from uavlds.config import WorldConfig, load_config

    if args.n < 1:
        raise UserError(f"--n: need at least one vehicle, got {args.n}")
    last = args.base_port + 10 * (args.n - 1)
    if args.base_port < 1 or last > 65535:
        raise UserError(
            f"--base-port {args.base_port}: the {args.n} vehicles need TCP ports {args.base_port}..{last}, "
            "which must lie in 1..65535"
        )
    if world is None:
        world = load_config(args.world) if args.world else WorldConfig()
    if buildings is None:
        from uavlds.world import World

        buildings = World(world, n_envs=1, seed=args.seed).buildings[0]
    config = FleetConfig(
        n=args.n,
        speedup=args.speedup,
        base_port=args.base_port,
        bind=args.bind,
        ekf_ready_s=args.ekf_ready_s,
        signing_key=load_signing_key(args.signing_key) if args.signing_key else None,
        wind=Wind(steady_ned_mps=args.wind, gust_std_mps=args.gust, seed=args.seed),
        params=dict(args.param),
        noise=SensorNoise(pos_std_m=args.noise_pos, vel_std_mps=args.noise_vel, seed=args.seed),
    )
    return Fleet(config, world, buildings)


def install_stop_handlers() -> list[bool]:
    """SIGTERM/SIGINT set a flag (so vehicles close their ports cleanly); returns the flag holder."""
    stop = [False]

    def handler(signum: int, frame: object) -> None:
        stop[0] = True

    signal.signal(signal.SIGTERM, handler)
    signal.signal(signal.SIGINT, handler)
    return stop


def _vehicles(args: argparse.Namespace) -> int:
    session = follower = None
    if args.zenoh_connect:  # first: a refused session opens no vehicle port
        from sim_bridge.world_server import BuildingsFollower, zenoh_session
        from uavlds.zenoh_net import load_fleet_key, security_from_arguments

        security = security_from_arguments(args)
        key = load_fleet_key(security.get("fleet_key"))
        session = zenoh_session(connect=args.zenoh_connect, security=security)
    fleet = fleet_from_args(args)
    stop = install_stop_handlers()
    if session is not None:
        follower = BuildingsFollower(session, args.fleet, fleet, key)
    with fleet:
        speed = "as fast as possible" if args.speedup == 0 else f"{args.speedup:g}x real time"
        print(f"sim-bridge: {len(fleet.vehicles)} vehicles, {speed}, MAVLink 2 over TCP on {args.bind}")
        for v in fleet.vehicles:
            print(f"  vehicle {v.index}: sysid {v.sysid}  tcp:{args.bind}:{v.port}")
        if args.bind not in ("127.0.0.1", "localhost"):
            print(f"sim-bridge: warning: the ports listen on {args.bind}, reachable from other hosts")
        sys.stdout.flush()
        try:
            fleet.run(args.duration, should_stop=lambda: stop[0])
        finally:
            if follower is not None:
                follower.close()
                session.close()
    print(f"sim-bridge: stopped at vehicle time {fleet.time_s:.1f} s")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    from sim_bridge.sitl import TUNINGS

    p = sub.add_parser(
        "vehicles",
        help="JSBSim quadrotors behind ArduPilot-Copter-like MAVLink endpoints",
        description=(
            "Run N JSBSim quadrotors in lock-step, each behind a MAVLink 2 TCP server that behaves "
            "like ArduPilot Copter 4.7 SITL (port BASE + 10 i, sysid i + 1). Connect with "
            "tcp:127.0.0.1:5760 (MAVProxy, pymavlink, flightlink). Ctrl-C or SIGTERM stops."
        ),
    )
    add_fleet_arguments(p)
    p.add_argument("--duration", type=float, default=None, help="stop after this many vehicle seconds")
    p.add_argument(
        "--zenoh-connect",
        nargs="*",
        default=[],
        metavar="ENDPOINT",
        help="follow a world server's buildings (e.g. tcp/127.0.0.1:7447) for DISTANCE_SENSOR",
    )
    p.add_argument("--fleet", default="sim", help="fleet name of the world server to follow (default 'sim')")
    add_security_arguments(p)
    p.set_defaults(func=_vehicles)

    p = sub.add_parser(
        "sitl",
        help="launch ArduPilot / PX4 SITL instances (you provide the binaries)",
        description=(
            "Start N real SITL instances as children (own working dir each, home at the world origin, "
            "sysid i + 1, parameters for unattended GUIDED / OFFBOARD flight) and stay their parent. "
            "ArduPilot: MAVLink on TCP 5760 + 10 i, and by default our JSBSim airframe as its physics "
            "over the JSON backend on UDP 9002 + 10 i. PX4: PX4's SIH quadrotor, offboard MAVLink on "
            "UDP 14540 + i for the lowest free instance numbers i (0-9). Without a binary, says how to build one."
        ),
    )
    p.add_argument("--autopilot", choices=("ardupilot", "px4"), required=True)
    p.add_argument("--binary", help="arducopter or px4 executable (default: looked up on PATH)")
    p.add_argument("--n", type=int, default=5, help="number of instances (default 5)")
    p.add_argument(
        "--physics",
        choices=("jsbsim", "builtin"),
        default="jsbsim",
        help="ArduPilot: our JSBSim airframe over the JSON backend (default) or SITL's own quad model",
    )
    p.add_argument("--world", metavar="FILE", help="world config YAML (unit_m, map) for start positions")
    p.add_argument("--workdir", help="root of the per-instance working directories (default: a temp dir)")
    p.add_argument(
        "--instance",
        type=int,
        default=0,
        metavar="I",
        help="ArduPilot: first instance number; vehicle k is -I I+k on TCP 5760 + 10 (I+k) (default 0)",
    )
    p.add_argument(
        "--speedup",
        type=float,
        default=1.0,
        metavar="X",
        help="simulation speed-up: ArduPilot --speedup, PX4 lock-step PX4_SIM_SPEED_FACTOR (default 1)",
    )
    p.add_argument(
        "--tuning",
        choices=TUNINGS,
        help="velocity response: tracking = tuned to follow the policy's moves as the kinematic world "
        "does, stock = the autopilot's own (default: tracking; "
        "docs/sim_bridge.md, 'Velocity response')",
    )
    p.set_defaults(func=_sitl)

    p = sub.add_parser(
        "world",
        help="world server: uavlds cargo rules and collisions on the vehicles' true positions, over Zenoh",
        description=(
            "Run the uavlds rules (attach, deliver, drop, collisions) on true vehicle positions and "
            "publish a WorldSnapshot on uavlds/<fleet>/world/state every step, with the episode phase "
            "(staging: fly to the spawn points; running; done) and the spawn positions. Positions come "
            "from JSBSim vehicles run in this process (--source fleet, the vehicles' options apply) or "
            "from the GLOBAL_POSITION_INT telemetry of vehicles elsewhere (--source mavlink --connect URL "
            "per vehicle). With --bundle, the world is the bundle's (the one its policy was trained in). "
            "Fewer vehicles than the world's UAVs fly as vehicles 0..N-1; the others are absent (flightlink "
            "sees them as absent peers; the rules park them out of reach). Prints the metric table after "
            "each episode."
        ),
    )
    p.add_argument("--source", choices=("fleet", "mavlink"), default="fleet")
    p.add_argument(
        "--connect",
        nargs="+",
        metavar="URL",
        help="--source mavlink: tcp:127.0.0.1:5760 ... one per vehicle (at most one per UAV of the world)",
    )
    p.add_argument(
        "--bundle",
        metavar="DIR",
        help="serve this policy bundle's world (--world then only replaces fields, e.g. episode_steps)",
    )
    p.add_argument("--fleet", default="sim", help="fleet name in the Zenoh keys (default 'sim')")
    p.add_argument(
        "--zenoh-listen", nargs="*", default=["tcp/127.0.0.1:7447"], help="Zenoh endpoints to listen on"
    )
    p.add_argument("--zenoh-connect", nargs="*", default=[], help="Zenoh endpoints to connect to")
    p.add_argument("--episodes", type=int, default=1, help="episodes to run (default 1)")
    add_fleet_arguments(
        p,
        n_help="--source fleet: vehicles that fly (default: one per UAV of the world; fewer: the rest absent)",
    )
    add_security_arguments(p)
    p.set_defaults(func=_world)

    p = sub.add_parser(
        "bench",
        help="real-time factor, step response, heuristic-trajectory tracking (--json: one JSON line last)",
        description=(
            "Real-time factor of 1, 5 and 20 hovering vehicles streaming telemetry to a client (one "
            "process), the step response to a 1 u position step, and the deviation from the heuristic "
            "policy's kinematic trajectory replayed as setpoints."
        ),
    )
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.add_argument(
        "--vehicles", default="1,5,20", help="fleet sizes for the real-time factor (default 1,5,20)"
    )
    p.add_argument(
        "--seconds", type=float, default=20.0, help="vehicle seconds timed per fleet size (default 20)"
    )
    p.add_argument("--plot", metavar="PNG", help="also draw the step response and the replay deviation")
    p.set_defaults(func=_bench)


def _sitl(args: argparse.Namespace) -> int:
    import tempfile
    from pathlib import Path

    import numpy as np

    from sim_bridge.sitl import (
        PX4_GCS_BASE_PORT,
        JsonBackend,
        Launcher,
        ardupilot_instances,
        find_binary,
        free_px4_indices,
        px4_instances,
        serve_backends,
    )
    from sim_bridge.vehicles import enu_u_to_ned_m, ground_positions
    from uavlds.config import WorldConfig, load_config
    from uavlds.geodesy import GeoOrigin

    if args.n < 1:
        raise UserError(f"--n: need at least one instance, got {args.n}")
    if args.instance < 0:
        raise UserError(f"--instance: must be >= 0, got {args.instance}")
    binary = find_binary(args.autopilot, args.binary)
    world = load_config(args.world) if args.world else WorldConfig()
    origin = GeoOrigin()
    workroot = Path(args.workdir) if args.workdir else Path(tempfile.mkdtemp(prefix="uavlds-sitl-"))
    backends: list[JsonBackend] = []
    starts = ground_positions(args.n, np.zeros((0, 6)), world)
    if args.autopilot == "ardupilot":
        json_host = "127.0.0.1" if args.physics == "jsbsim" else None
        instances = ardupilot_instances(
            binary,
            args.n,
            workroot,
            origin,
            json_host,
            args.instance,
            [enu_u_to_ned_m(s, world.unit_m) for s in starts],
            tuning=args.tuning,
        )
        for inst in instances:
            inst.argv += ["--speedup", f"{args.speedup:g}"]
        try:
            backends = [
                JsonBackend(inst.home, (0.0, 0.0, 0.0), inst.json_port) for inst in instances if json_host
            ]
        except OSError as exc:
            for b in backends:
                b.close()
            raise UserError(f"JSON backend: cannot bind its UDP port ({exc.strerror})") from None
    else:
        indices = free_px4_indices(args.n)  # another user's instance keeps its number
        instances = px4_instances(
            binary,
            args.n,
            workroot,
            origin,
            args.speedup,
            indices,
            tuning=args.tuning,
        )
    launcher = Launcher(instances)
    stop = install_stop_handlers()
    try:
        launcher.start()
        print(
            f"sim-bridge: {args.n} {args.autopilot} SITL instances from {binary}, working dirs under {workroot}"
        )
        for k, inst in enumerate(instances):
            extra = f"  JSON physics on udp:{inst.json_port}" if inst.json_port else ""
            if args.autopilot == "ardupilot":
                sysid, where = k + 1, "  flightlink --origin " + " ".join(f"{c:g}" for c in starts[k])
            else:  # PX4 takes its MAV_SYS_ID from the instance number
                sysid, where = inst.index + 1, f"  GCS link udp:127.0.0.1:{PX4_GCS_BASE_PORT + inst.index}"
            print(f"  instance {inst.index}: sysid {sysid}  {inst.mavlink}{extra}{where}")
        if args.autopilot == "ardupilot":
            print(
                "sim-bridge: warning: ArduPilot SITL binds its TCP ports on ALL interfaces; "
                "firewall them on a shared network. The simulation starts when a client connects "
                "to the first port; the second (5762 + 10 i) opens after that."
            )
        sys.stdout.flush()

        problems: list[str] = []

        def should_stop() -> bool:
            problem = launcher.problem()
            if problem:
                problems.append(problem)
                print(f"sim-bridge: {problem}", file=sys.stderr)
            return stop[0] or bool(problem)

        serve_backends(backends, should_stop)
    finally:
        launcher.stop()
        for b in backends:
            b.close()
    return 1 if problems else 0


def _world(args: argparse.Namespace) -> int:
    from sim_bridge.world_server import (
        TelemetryPositions,
        WorldServer,
        run_with_fleet,
        run_with_telemetry,
        zenoh_session,
    )
    from uavlds import wire
    from uavlds.config import WorldConfig, load_config
    from uavlds.zenoh_net import load_fleet_key, security_from_arguments

    if args.bundle:
        from pathlib import Path

        from sim_bridge.eval import bundle_world

        world = bundle_world(Path(args.bundle), args.world, None, option="--world")
    else:
        world = load_config(args.world) if args.world else WorldConfig()
    if args.source == "fleet":
        args.n = world.n_uavs if args.n is None else args.n
        if not 1 <= args.n <= world.n_uavs:
            raise UserError(
                f"--n {args.n}: the world has {world.n_uavs} UAVs; fly 1 to {world.n_uavs} of them"
            )
        n_vehicles = args.n
    else:
        n_vehicles = len(args.connect or [])
        if not 1 <= n_vehicles <= world.n_uavs:
            raise UserError(
                f"--connect: give one MAVLink URL per vehicle, 1 to {world.n_uavs} (the world's UAVs), "
                f"got {n_vehicles}"
            )
    security = security_from_arguments(args)
    session = zenoh_session(args.zenoh_listen, args.zenoh_connect, security)
    key = wire.world_state_key(args.fleet)
    publisher = session.declare_publisher(key)
    fleet_key = load_fleet_key(security.get("fleet_key"))

    def publish(body: bytes) -> None:
        publisher.put(body if fleet_key is None else wire.seal(body, fleet_key, key))

    stop = install_stop_handlers()
    fleet = None
    server = WorldServer(
        world,
        episodes=args.episodes,
        seed=args.seed,
        publish=publish,
        on_episode=lambda b: fleet.set_buildings(b) if fleet is not None else None,
        report=lambda table: print(f"\nepisode finished:\n{table}\n", flush=True),
        name=args.source,
        n_vehicles=n_vehicles,
    )
    absent = world.n_uavs - n_vehicles
    print(
        f"sim-bridge world: fleet {args.fleet!r}, publishing {key} on {args.zenoh_listen or args.zenoh_connect}; "
        f"{n_vehicles} of the world's {world.n_uavs} UAVs fly"
        + (f" (vehicles {n_vehicles}..{world.n_uavs - 1} absent)" if absent else "")
    )
    try:
        if args.source == "fleet":
            fleet = fleet_from_args(args, buildings=server.world.buildings[0], world=world)
            for v in fleet.vehicles:
                print(f"  vehicle {v.index}: sysid {v.sysid}  tcp:{args.bind}:{v.port}")
            sys.stdout.flush()
            with fleet:
                run_with_fleet(fleet, server, lambda: stop[0])
        else:
            source = TelemetryPositions(args.connect, world.unit_m)
            try:
                run_with_telemetry(source, server, lambda: stop[0])
            finally:
                source.close()
    finally:
        publisher.undeclare()
        session.close()
    done = server.result()
    if done.n_episodes:
        from uavlds.evaluation import format_table

        print(format_table({args.source: done}))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from sim_bridge.bench import main_bench

    try:
        counts = tuple(int(c) for c in args.vehicles.split(","))
    except ValueError:
        raise UserError(f"--vehicles: comma-separated vehicle counts, got {args.vehicles!r}") from None
    return main_bench(args.json, counts, args.seconds, args.plot)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sim-bridge",
        description="Simulated vehicles for uavlds: JSBSim quadrotors behind MAVLink, SITL, world server.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log at INFO level")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    register(sub)
    for name in _MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    logging.basicConfig(
        level=logging.INFO if ("-v" in argv or "--verbose" in argv) else logging.WARNING,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    return run(argv, build_parser())


if __name__ == "__main__":
    sys.exit(main())
