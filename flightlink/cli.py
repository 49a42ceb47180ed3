"""The ``flightlink`` command: ``run`` a vehicle, ``replay`` or ``plot`` a run's logs, ``bench`` the runtime.

Errors that are the user's to fix (a wrong bundle, an unreachable autopilot, a bad config
field) and flight-ending events (link lost, mode taken away) print one line and exit with
2 (user error) or 3 (the flight was ended by the vehicle or the link); no traceback.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path
from typing import Any

from uavlds.zenoh_net import add_security_arguments

EXIT_USER, EXIT_FLIGHT = 2, 3


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    """Nested config overrides from the command line (only the options given)."""
    out: dict[str, Any] = {"fleet": args.fleet}
    link: dict[str, Any] = {}
    if args.connect is not None:  # an empty URL is refused, not taken for the default
        link["connect"] = args.connect
    if args.autopilot:
        link["autopilot"] = args.autopilot
    if args.signing_key:
        link["signing_key"] = args.signing_key
    if link:
        out["link"] = link
    from uavlds.zenoh_net import security_from_arguments

    zenoh: dict[str, Any] = security_from_arguments(args)
    if args.zenoh_listen:
        zenoh["listen"] = args.zenoh_listen
    if args.zenoh_connect:
        zenoh["connect"] = args.zenoh_connect
    if zenoh:
        out["zenoh"] = zenoh
    if args.setpoint_mode:
        out["setpoints"] = {"mode": args.setpoint_mode}
    if args.on_exit:
        out.setdefault("safety", {})["on_exit"] = args.on_exit
    if args.origin:
        out["origin_enu_u"] = args.origin
    if args.world_origin:
        out["world_origin_geo"] = args.world_origin
    if args.log_dir:
        out["log_dir"] = args.log_dir
    if args.bundle_key:
        out["bundle_key"] = args.bundle_key
    if args.require_signed_bundle:
        out["require_signed_bundle"] = True
    return out


def cmd_run(args: argparse.Namespace) -> int:
    from flightlink.config import load_fleet_config
    from flightlink.loop import fly, install_stop_signals

    cfg = load_fleet_config(args.config, args.vehicle, _overrides(args))
    stop = install_stop_signals()
    summary = fly(cfg, args.bundle, stop, max_decisions=args.max_decisions)
    if "decisions" not in summary:
        print(f"flightlink: vehicle {cfg.vehicle_id}: stopped {summary['stopped']}")
        return 0
    d = summary["decisions"]
    safety = {k[7:]: v for k, v in d.items() if k.startswith("safety_")}
    by_policy = d.get("phase_running", 0)
    print(
        f"flightlink: vehicle {cfg.vehicle_id}: {d.get('decisions', 0)} decisions, {by_policy} by the policy"
        + (" (no world server was heard)" if d.get("phase_no_world") == d.get("decisions") else "")
        + f", safety interventions {safety or 'none'}, latency p99 {summary['latency_ms']['p99']:.2f} ms"
    )
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from flightlink.log import replay

    report = replay(args.log, args.bundle, args.vehicle)
    if not report.decisions:
        held = ", ".join(f"{phase} {n}" for phase, n in sorted(report.held.items())) or "none"
        print(
            f"replayed 0 decisions: the policy never decided in this log (decisions by phase: {held}); "
            "nothing to compare. 'no_world' means no world server was heard: start sim-bridge world"
        )
        return 1
    print(f"replayed {report.decisions} decisions; max |logit difference| {report.max_logit_diff:.3g}")
    if not report.differ:
        print("every decision is the same as logged")
        return 0
    print(f"{len(report.differ)} decisions differ:")
    print(f"{'seq':>6} {'t_s':>9} {'logged':>7} {'replayed':>8}")
    for row in report.differ[: args.show]:
        print(f"{row['seq']:>6} {row['t_s']:>9.2f} {row['logged']:>7} {row['replayed']:>8}")
    if len(report.differ) > args.show:
        print(f"... and {len(report.differ) - args.show} more")
    return 1


def cmd_plot(args: argparse.Namespace) -> int:
    from flightlink.plot import load_flight, plot_flight

    flight = load_flight(args.run)
    out = plot_flight(flight, args.out or Path(args.run) / "flight.png")
    print(f"picture: {out}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from flightlink.bench import run_bench

    return run_bench(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flightlink",
        description="The onboard policy process of one UAV: MAVLink to its autopilot, Zenoh to its peers, "
        "the ONNX actor of a policy bundle in between, behind a safety layer.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    run = sub.add_parser(
        "run",
        help="fly one vehicle: connect, GUIDED/OFFBOARD, arm, take off, fly the policy, hold or land",
        description="Fly one vehicle with a policy bundle until SIGINT/SIGTERM (then hold or land).",
    )
    run.add_argument("--bundle", required=True, help="policy bundle directory (manifest.json + ONNX actors)")
    run.add_argument("--connect", help="autopilot URL: tcp:HOST:PORT, udpin:HOST:PORT or udpout:HOST:PORT")
    run.add_argument("--vehicle", type=int, required=True, help="vehicle index in the fleet (its actor)")
    run.add_argument("--fleet", required=True, help="fleet name (Zenoh key prefix uavlds/<fleet>/)")
    run.add_argument("--autopilot", choices=("ardupilot", "px4"), help="flight stack (default ardupilot)")
    run.add_argument("--config", help="fleet YAML (shared settings + vehicles: {ID: overrides})")
    run.add_argument(
        "--zenoh-listen", action="append", metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447 (repeat)"
    )
    run.add_argument(
        "--zenoh-connect", action="append", metavar="ENDPOINT", help="a peer, world server or router"
    )
    run.add_argument("--setpoint-mode", choices=("velocity", "position"), help="type_mask 3527 or 3576")
    run.add_argument("--on-exit", choices=("hold", "land"), help="what SIGINT/SIGTERM does")
    run.add_argument(
        "--origin", type=float, nargs=3, metavar=("X", "Y", "Z"), help="world ENU (u) of LOCAL_NED origin"
    )
    run.add_argument(
        "--world-origin",
        type=float,
        nargs=3,
        metavar=("LAT", "LON", "ALT"),
        help="geodetic anchor of the world origin (deg, deg, m AMSL): place LOCAL_NED by GPS_GLOBAL_ORIGIN",
    )
    run.add_argument("--signing-key", help="MAVLink 2 signing key file (64 hex digits or a passphrase)")
    add_security_arguments(run)
    run.add_argument("--log-dir", help="where run folders go (default runs/flightlink)")
    run.add_argument(
        "--bundle-key", metavar="FILE", help="bundle key: the manifest's signature must match it"
    )
    run.add_argument(
        "--require-signed-bundle", action="store_true", help="refuse to start without --bundle-key"
    )
    run.add_argument("--max-decisions", type=int, help="end the flight (hold/land) after this many decisions")
    run.set_defaults(func=cmd_run)

    rp = sub.add_parser(
        "replay",
        help="re-run a decision log through a bundle's model offline and show where decisions differ",
        description="Feed every logged observation to the bundle's actor; exit 1 if any action differs.",
    )
    rp.add_argument("log", help="decisions.jsonl or its run folder")
    rp.add_argument("--bundle", required=True, help="policy bundle directory")
    rp.add_argument("--vehicle", type=int, help="actor to use (default: the logged vehicle's)")
    rp.add_argument("--show", type=int, default=20, help="differing decisions to list")
    rp.set_defaults(func=cmd_replay)

    pl = sub.add_parser(
        "plot",
        help="one PNG of a run: track (top view), commanded vs achieved velocity, safety interventions",
        description="Draw a run folder's tlog and decision log into one PNG (default RUN_DIR/flight.png).",
    )
    pl.add_argument("run", metavar="RUN_DIR", help="a flightlink run folder (decisions.jsonl + mavlink.tlog)")
    pl.add_argument("--out", metavar="FILE", help="the PNG to write (default RUN_DIR/flight.png)")
    pl.set_defaults(func=cmd_plot)

    bench = sub.add_parser(
        "bench",
        help="decision latency, setpoint jitter, start-up, memory, Zenoh peer latency (5 and 50 vehicles)",
        description="Benchmarks of the onboard runtime on this machine; --json prints one JSON object last.",
    )
    bench.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    bench.add_argument("--bundle", help="bundle to time (default bundles/default, else a generated one)")
    bench.add_argument("--decisions", type=int, default=2000, help="decisions to time")
    bench.add_argument("--peer-seconds", type=float, default=4.0, help="seconds per peer-latency run")
    bench.set_defaults(func=cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    # An onboard process stays small: the map ray-cast (a 9-ray, few-box loop) runs as plain
    # Python instead of importing numba (tens of MB and a compile at the first decision).
    os.environ.setdefault("UAVLDS_NO_JIT", "1")
    parser = build_parser()
    args = parser.parse_args(argv)
    level = (logging.WARNING, logging.INFO, logging.DEBUG)[min(args.verbose, 2)]
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USER
    from flightlink.errors import FlightlinkError

    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("flightlink: interrupted", file=sys.stderr)
        return 130
    except FlightlinkError as exc:
        print(f"flightlink: error: {exc}", file=sys.stderr)
        return EXIT_USER if exc.user_error else EXIT_FLIGHT
    except Exception as exc:
        if getattr(exc, "user_error", False):  # BundleError, ConfigError of the shared packages
            print(f"flightlink: error: {exc}", file=sys.stderr)
            return EXIT_USER
        from uavlds.config import ConfigError

        if isinstance(exc, ConfigError):
            print(f"flightlink: error: {exc}", file=sys.stderr)
            return EXIT_USER
        raise


if __name__ == "__main__":
    sys.exit(main())
