"""``sim-bridge eval``: its options, the world it flies, and what it writes under ``--out``."""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sim_bridge.eval.children import EvalError
from sim_bridge.eval.figures import plot_episode
from sim_bridge.eval.harness import Flight, HarnessRun
from sim_bridge.eval.metrics import (
    ActionRecorder,
    decision_stats,
    interventions,
    interventions_table,
    kinematic_tracking,
    timing_line,
)
from sim_bridge.eval.study import Study, sitl_tuning
from sim_bridge.eval.study import identity as study_identity
from uavlds.config import WorldConfig, config_from_dict, config_to_dict, load_config
from uavlds.evaluation import format_table

if TYPE_CHECKING:
    from uavlds.evaluation import EvalResult

AIRFRAMES = ("jsbsim", "ardupilot", "ardupilot-json", "px4")


def bundle_world(
    bundle: Path, config: Path | None, n_vehicles: int | None, option: str = "--config"
) -> WorldConfig:
    """The world to fly: the bundle's own (the world it was trained in), with the fields that
    ``config`` (given as ``option``) sets replacing its values (e.g. only ``episode_steps: 400``),
    checked against what the bundle fixes."""
    import yaml

    from policy_export.bundle import read_manifest  # torch-free: checks hashes and layout

    manifest = read_manifest(bundle)
    own = config_from_dict(manifest["world"])
    world = own
    if config:
        load_config(config)  # a clear error for an unreadable file or a bad field
        raw = yaml.safe_load(Path(config).read_text()) or {}
        raw = raw.get("world") or {} if "world" in raw else raw
        merged = {**config_to_dict(own), **raw}
        merged["rewards"] = {**config_to_dict(own)["rewards"], **(raw.get("rewards") or {})}
        world = config_from_dict(merged)
    fixed = ("n_uavs", "dt_s", "speed_u_per_s", "unit_m")
    for name in fixed:
        if getattr(world, name) != getattr(own, name):
            raise EvalError(
                f"{option} {config}: {name} = {getattr(world, name)}, but the bundle was trained with "
                f"{getattr(own, name)} (flightlink flies the bundle's); change only the other fields"
            )
    if n_vehicles is not None and n_vehicles != world.n_uavs:
        raise EvalError(
            f"--n-vehicles {n_vehicles}: the bundle has {world.n_uavs} actors (one per vehicle); "
            f"pass --n-vehicles {world.n_uavs} or a bundle trained for {n_vehicles} UAVs"
        )
    return world


def run_eval(args: argparse.Namespace) -> int:
    """``sim-bridge eval``: kinematic evaluation, the simulated flight, the table and the figures."""
    from policy_export.bundle import load_bundle
    from uavlds.evaluation import EvalResult
    from uavlds.render import record_episode

    if args.episodes < 1:
        raise EvalError(f"--episodes: must be at least 1, got {args.episodes}")
    if args.kinematic_draws < 1:
        raise EvalError(f"--kinematic-draws: must be at least 1, got {args.kinematic_draws}")
    if args.stop_after is not None and args.stop_after < 1:
        raise EvalError(f"--stop-after: must be at least 1, got {args.stop_after}")
    bundle = Path(args.bundle)
    world = bundle_world(bundle, args.config, args.n_vehicles)
    if args.airframe != "jsbsim":  # before any work: say how to get a missing SITL binary
        from sim_bridge.sitl import find_binary

        args.binary = str(find_binary("px4" if args.airframe == "px4" else "ardupilot", args.binary))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    study = Study(out, study_identity(args, bundle, config_to_dict(world)))
    first = study.open(args.resume)
    _clear_logs(out / "logs", keep=study.fleets())
    last = args.episodes if args.stop_after is None else min(args.episodes, first + args.stop_after)
    speed = "as fast as possible" if args.speedup == 0 else f"{args.speedup:g}x real time"
    todo = f"episodes {first} to {last - 1} of {args.episodes}" if first < last else "no episode left"
    print(
        f"sim-bridge eval: {bundle} on {world.n_uavs} {args.airframe} vehicles, {todo} "
        f"from seed {args.seed}, {world.episode_steps} steps of {world.dt_s:g} s, {speed}; output in {out}"
        + (f" ({first} finished before, kept)" if first else ""),
        flush=True,
    )
    kinematic, draws = kinematic_reference(bundle, world, args.episodes, args.seed, args.kinematic_draws)
    policy = load_bundle(bundle)
    recorder = ActionRecorder(policy)
    recording = record_episode(recorder, world, seed=args.seed)

    flight = Flight(EvalResult.from_records(args.airframe, [], args.seed, world))
    if first < last:
        part = {"first_episode": first, "speedup": args.speedup, "loadavg_start": list(os.getloadavg())}
        harness = HarnessRun(args, bundle, world, out, first, last, on_episode_done=study.save_episode)
        flight = harness.fly()
        part.update(
            fleet=harness.fleet_name,
            episodes_flown=flight.episodes,
            wall_s=round(flight.wall_s, 1),
            loadavg_end=list(os.getloadavg()),
            problems=flight.events,
        )
        study.end_part(part)
    records = study.records()
    result = EvalResult.from_records(args.airframe, [r["metrics"] for r in records], args.seed, world)
    windows = [tuple(r["window_s"]) for r in records]
    counts = _interventions(out / "logs", records)
    timing = decision_stats(out / "logs", world.dt_s)
    timing["kinematic_tracking_err_u_per_s"] = kinematic_tracking(recording, recorder.actions)
    results = {"kinematic": kinematic}
    if records:
        results[args.airframe] = result
    lines = [
        f"{bundle}: seed {args.seed}, mean ± 95 % CI over episodes ({len(records)} of {args.episodes} flown"
        + (f", in {len(study.parts)} parts" if len(study.parts) > 1 else "")
        + f"; kinematic: each world's mean over {len(draws)} draws of the moves)",
        format_table(results),
        *([retained_line(result, kinematic, draws)] if records else []),
        interventions_table(counts),
        timing_line(timing),
    ]
    running_vehicle_s = sum(r["running_vehicle_s"] for r in records)
    running_wall_s = sum(r["running_wall_s"] for r in records)
    achieved = running_vehicle_s / running_wall_s if running_wall_s else math.nan
    max_gap_s = max([flight.max_tick_gap_wall_s] + [r["max_tick_gap_wall_s"] for r in records])
    lines.append(
        f"clock: {achieved:.1f}x real time achieved while running (asked {args.speedup:g}x; 0 = max); "
        f"longest stall between control ticks {max_gap_s * 1000:.0f} ms wall"
        if math.isfinite(achieved)
        else "clock: not measured (no episode finished)"
    )
    lines += [f"problem: {e}" for e in flight.events]
    table = "\n".join(lines)
    (out / "table.txt").write_text(table + "\n")
    figures: list[Path] = []
    if records:
        tracks = [study.track(k) for k in range(len(records))]
        figures = list(plot_episode(recording, tracks[0], args.airframe, out))
        np.savez_compressed(
            out / "tracks.npz",
            kinematic_episode0=recording.pos,
            **{f"{args.airframe}_episode{k}": t for k, t in enumerate(tracks)},
        )
    doc = {
        "bundle": str(bundle),
        "airframe": args.airframe,
        "autopilot_tuning": sitl_tuning(args),
        "seed": args.seed,
        "episodes_asked": args.episodes,
        "speedup": args.speedup,
        "world": config_to_dict(world),
        "wall_s": round(sum(p["wall_s"] for p in study.parts), 1),
        "achieved_speedup": achieved if math.isfinite(achieved) else None,
        "max_tick_gap_wall_s": max_gap_s,
        "results": {n: r.to_dict() for n, r in results.items()},
        "per_episode": {n: {k: _nulls(v) for k, v in r.episodes.items()} for n, r in results.items()},
        "kinematic_draws": [_nulls(d.episodes["score"]) for d in draws],
        "safety_interventions": {k: _nulls(v) for k, v in counts.items()},
        "decision_stats": {k: (v if math.isfinite(v) else None) for k, v in timing.items()},
        "windows_s": windows,
        "parts": study.parts,
        "problems": flight.events,
    }
    (out / "metrics.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    print()
    print(table)
    print(f"\nwritten: {out / 'table.txt'}, {out / 'metrics.json'}, logs in {out / 'logs'}")
    for f in figures:
        print(f"picture: {f}")
    if args.json:
        print(json.dumps({k: doc[k] for k in ("airframe", "seed", "wall_s", "results", "problems")}))
    if flight.interrupted:
        return 130
    return 1 if flight.events else 0


def kinematic_reference(
    bundle: Path, world: WorldConfig, episodes: int, seed: int, draws: int
) -> tuple[EvalResult, list[EvalResult]]:
    """The kinematic side: each world's metrics averaged over ``draws`` runs of the bundle, its
    moves drawn with sample seeds 0 .. draws - 1 (a greedy bundle gives the same run each time).

    A sampled policy's Score on one world varies by several points from draw to draw (the
    paper-world bundle: SD 1.2-5.0 over 8 draws), and the flight is one more draw, not the same
    one, so the flown Score is compared with the policy's mean on each world.
    Returns (the averaged :class:`uavlds.evaluation.EvalResult`, every draw's result).
    """
    from policy_export.bundle import load_bundle
    from uavlds.evaluation import EvalResult, evaluate

    runs = [
        evaluate(load_bundle(bundle, sample_seed=k), world, episodes, seed, name=f"kinematic draw {k}")
        for k in range(draws)
    ]
    with warnings.catch_warnings():  # ship time: NaN in the draws that did not ship everything
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = {key: np.nanmean([r.episodes[key] for r in runs], axis=0) for key in runs[0].episodes}
    return EvalResult(name="kinematic", episodes=mean, seed=seed, config=world), runs


def retained_line(flown: EvalResult, kinematic: EvalResult, draws: list[EvalResult]) -> str:
    """The flown Score as a share of the kinematic one, over the episodes flown; beside it, the
    share against the first draw alone (what studies before ``--kinematic-draws`` compared with)."""
    n = flown.n_episodes
    score = float(np.mean(flown.episodes["score"]))
    kin, first = (float(np.mean(r.episodes["score"][:n])) for r in (kinematic, draws[0]))
    share = f"{score / kin:.0%}" if kin else "-"
    return (
        f"Score retained: {share} ({score:.2f} flown against the kinematic {kin:.2f}, the mean of "
        f"{len(draws)} draws on the same {n} worlds; against the first draw alone ({first:.2f}): "
        + (f"{score / first:.0%})" if first else "-)")
    )


def _interventions(logs: Path, records: list[dict]) -> dict[str, np.ndarray]:
    """Safety interventions per finished episode, each counted in the logs of the part that flew it
    (every part's vehicle clock starts anew); NaN for the episodes of a part whose logs are not
    here (a study resumed from committed episodes), so that they count as unknown, not as none."""
    n = len(records)
    counts: dict[str, np.ndarray] = {"total": np.full(n, np.nan)}
    for fleet in dict.fromkeys(r["fleet"] for r in records):
        if not any(logs.glob(f"{fleet}-v*/decisions.jsonl")):
            continue
        ks = [k for k, r in enumerate(records) if r["fleet"] == fleet]
        part = interventions(logs, [tuple(records[k]["window_s"]) for k in ks], fleet)
        for name, v in part.items():
            counts.setdefault(name, np.full(n, np.nan))[ks] = v
    logged = np.isfinite(counts["total"])
    for v in counts.values():  # a rule that never fired in a logged part: 0 there
        v[logged & ~np.isfinite(v)] = 0.0
    return counts


def _clear_logs(logs: Path, keep: set[str]) -> None:
    """Remove the logs of an earlier run in the same ``--out`` (they would be counted again), but
    those of the parts whose episodes a resumed study keeps (fleet names ``keep``)."""
    if not logs.exists():
        return
    entries = list(logs.iterdir())
    ours = [p for p in entries if "-v" in p.name and (p.is_dir() or p.name.endswith(".out"))]
    if len(ours) != len(entries):
        raise EvalError(f"--out: {logs} holds files this harness did not write; choose another --out")
    for p in ours:
        if p.name.split("-")[0] not in keep:
            shutil.rmtree(p) if p.is_dir() else p.unlink()


def _nulls(x: np.ndarray) -> list[float | None]:
    """Per-episode values for JSON: NaN (e.g. no ship time) becomes null."""
    return [float(v) if math.isfinite(v) else None for v in x]


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``sim-bridge eval`` (called by :mod:`sim_bridge.cli`)."""
    from sim_bridge.cli import parse_speedup
    from sim_bridge.sitl import TUNINGS

    p = sub.add_parser(
        "eval",
        help="SITL-in-the-loop evaluation: fly a bundle through flightlink, side by side with the kinematic run",
        description=(
            "Start the world server, N simulated vehicles and one flightlink process per vehicle (only "
            "MAVLink and Zenoh between them), fly K episodes from the same seeds as a kinematic "
            "evaluation of the same bundle, and write both metric tables side by side, a top-view and "
            "a 3-D figure of episode 0 with the kinematic tracks overlaid, and every vehicle's logs."
        ),
    )
    p.add_argument("--bundle", required=True, metavar="DIR", help="policy bundle directory (uavlds export)")
    p.add_argument(
        "--airframe",
        choices=AIRFRAMES,
        default="jsbsim",
        help="jsbsim: the bridge's JSBSim quadrotors (default); ardupilot: ArduCopter SITL; "
        "ardupilot-json: ArduCopter flying our JSBSim airframe; px4: PX4 SITL (SIH)",
    )
    p.add_argument("--episodes", type=int, default=1, metavar="K", help="episodes on each side (default 1)")
    p.add_argument(
        "--speedup",
        type=parse_speedup,
        default=10.0,
        metavar="X",
        help="vehicle seconds per wall second; 'max' = as fast as possible (default 10)",
    )
    p.add_argument("--out", default="out/eval", metavar="DIR", help="output directory (default out/eval)")
    p.add_argument(
        "--n-vehicles", type=int, metavar="N", help="vehicles (default and only choice: the bundle's UAVs)"
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="world YAML whose fields replace the bundle's world (e.g. just 'episode_steps: 400'); "
        "n_uavs, dt_s, speed_u_per_s and unit_m must stay the bundle's",
    )
    p.add_argument(
        "--seed", type=int, default=0, metavar="S", help="seed of the episodes (as uavlds eval --seed)"
    )
    p.add_argument(
        "--kinematic-draws",
        type=int,
        default=16,
        metavar="K",
        help="kinematic runs per world, the moves drawn with sample seeds 0..K-1; the kinematic side "
        "is their mean, since one draw of a sampled policy's Score varies by several points (default 16)",
    )
    p.add_argument(
        "--flightlink-config",
        type=Path,
        metavar="FILE",
        help="fleet YAML passed to every flightlink (--config), e.g. other safety settings",
    )
    p.add_argument(
        "--binary", metavar="PATH", help="SITL executable for ardupilot/px4 (default: looked up on PATH)"
    )
    p.add_argument(
        "--sitl-instance",
        type=int,
        metavar="I",
        help="ArduPilot: first SITL instance number (vehicle k is -I I+k: TCP 5760+10(I+k)...); "
        "default: the first from 0 whose ports are free",
    )
    p.add_argument(
        "--tuning",
        choices=TUNINGS,
        help="SITL velocity response: tracking = tuned to the policy's moves (sitl.ARDUPILOT_TRACKING / "
        "PX4_TRACKING), stock = the autopilot's own (default: tracking)",
    )
    p.add_argument(
        "--timeout-s", type=float, default=None, metavar="S", help="end the run after this many wall seconds"
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the episodes an earlier run of the same study finished in --out and fly the rest "
        "(nothing there: start at episode 0)",
    )
    p.add_argument(
        "--stop-after",
        type=int,
        metavar="N",
        help="end this run after N more finished episodes (continue it with --resume)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object as the last line")
    p.set_defaults(func=run_eval)
