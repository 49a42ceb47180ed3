"""What the decision logs say: safety interventions per episode, decision timing, velocity tracking."""

from __future__ import annotations

import json
import logging
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)


def interventions(
    log_root: Path, windows: list[tuple[float, float]], fleet: str = "*"
) -> dict[str, np.ndarray]:
    """Safety-layer overrides per episode, by rule: name -> (K,) counts summed over vehicles.

    A decision of one of ``fleet``'s vehicles counts for episode k when its phase was
    ``running`` and its vehicle time lies in episode k's window. ``total`` sums the rules.
    """
    counts: dict[str, np.ndarray] = {"total": np.zeros(len(windows))}
    if not windows:
        return counts
    starts = np.array([w[0] for w in windows])
    ends = np.array([w[1] for w in windows])
    for path in sorted(log_root.glob(f"{fleet}-v*/decisions.jsonl")):
        for line in path.read_text().splitlines():
            if '"kind":"decision"' not in line or '"phase":"running"' not in line:
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:  # the last line of a killed process
                continue
            k = int(np.searchsorted(starts, rec["t_s"], side="right")) - 1
            if k < 0 or rec["t_s"] > ends[k] or not rec.get("overrides"):
                continue
            for name in rec["overrides"]:
                counts.setdefault(name, np.zeros(len(windows)))[k] += 1
                counts["total"][k] += 1
    return counts


def decision_stats(log_root: Path, dt_s: float) -> dict[str, float]:
    """Decision timing and tracking, from every vehicle's decision log.

    - ``decisions``, ``skipped_ticks``: decisions taken and decision periods the vehicle's
      clock passed without one (flightlink fell behind the simulator);
    - ``latency_p99_ms``: the worst vehicle's 99th percentile (telemetry in to setpoint out);
    - ``tracking_err_u_per_s``: mean |achieved - commanded| velocity over a decision period
      (running phase, consecutive decisions one period apart within 10 %: PX4's telemetry
      times fall a few ms off the period; the kinematic world's own lag model makes this
      non-zero too), and its 95th percentile ``tracking_err_p95``;
    - ``decision_errors``, ``position_lost``: decisions that failed (held instead) and times
      position telemetry went stale (held), summed over the vehicles; ``inputs_dropped``:
      Zenoh payloads and telemetry messages flightlink refused (malformed, implausible, badly
      signed, untrusted): a fleet that flew on through a faulty input says so here.
    """
    skipped = decisions = decision_errors = position_lost = dropped = 0
    p99s: list[float] = []
    errs: list[float] = []
    for path in sorted(log_root.glob("*/decisions.jsonl")):
        prev = None
        for line in path.read_text().splitlines():
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            if rec.get("kind") == "summary":
                decisions += rec["decisions"].get("decisions", 0)
                skipped += rec["decisions"].get("skipped_ticks", 0)
                decision_errors += rec["decisions"].get("decision_error", 0)
                position_lost += rec["decisions"].get("position_lost", 0)
                counters = {**rec.get("zenoh", {}), **rec.get("link", {})}
                dropped += sum(n for name, n in counters.items() if _REFUSED.search(name))
                p99s.append(rec["latency_ms"]["p99"])
            if rec.get("kind") != "decision" or rec.get("phase") != "running" or "vel_enu" not in rec:
                prev = None
                continue
            gap_s = rec["t_s"] - prev["t_s"] if prev is not None else math.nan
            if abs(gap_s - dt_s) < 0.1 * dt_s:
                achieved = (np.array(rec["pos_enu"]) - np.array(prev["pos_enu"])) / gap_s
                errs.append(float(np.linalg.norm(achieved - np.array(prev["vel_enu"]))))
            prev = rec
    e = np.array(errs) if errs else np.full(1, np.nan)
    return {
        "decisions": float(decisions),
        "skipped_ticks": float(skipped),
        "latency_p99_ms": max(p99s, default=math.nan),
        "tracking_err_u_per_s": float(np.mean(e)),
        "tracking_err_p95": float(np.percentile(e, 95)),
        "decision_errors": float(decision_errors),
        "position_lost": float(position_lost),
        "inputs_dropped": float(dropped),
    }


_REFUSED = re.compile(r"malformed|implausible|untrusted|foreign|bad_signature|bad_data")
"""flightlink's counters of inputs it refused (its summary's ``zenoh`` and ``link`` sections)."""


class ActionRecorder:
    """Wraps a policy and keeps every action it took (for the kinematic tracking figure)."""

    def __init__(self, policy: Any) -> None:
        self.policy, self.actions = policy, []

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = self.policy.act(obs)
        self.actions.append(a[0].copy())
        return a


def kinematic_tracking(rec: Any, actions: list[np.ndarray]) -> float:
    """Mean |achieved - commanded| velocity (u/s) of a kinematic recording: the world's own lag."""
    from uavlds.layout import ACTION_DIRECTIONS

    cfg = rec.config
    steps = min(len(actions), rec.steps)
    if not steps:
        return math.nan
    achieved = np.diff(rec.pos[: steps + 1], axis=0) / cfg.dt_s
    commanded = ACTION_DIRECTIONS[np.stack(actions[:steps])] * cfg.speed_u_per_s
    return float(np.linalg.norm(achieved - commanded, axis=-1).mean())


def timing_line(timing: dict[str, float]) -> str:
    """The decision-timing and tracking line of the table (no figure where nothing was measured)."""
    if not timing["decisions"]:
        return "decision timing (flightlink): no decision taken"
    if timing["decision_errors"] or timing["position_lost"] or timing["inputs_dropped"]:
        log.warning(
            "flightlink held through faults: %d failed decisions, %d position-telemetry losses, "
            "%d refused inputs (see each vehicle's decisions.jsonl summary)",
            timing["decision_errors"],
            timing["position_lost"],
            timing["inputs_dropped"],
        )
    line = (
        f"decision timing (flightlink): {timing['decisions']:.0f} decisions, {timing['skipped_ticks']:.0f} "
        f"periods skipped, latency p99 {timing['latency_p99_ms']:.1f} ms (worst vehicle); "
    )
    if not math.isfinite(timing["tracking_err_u_per_s"]):
        return line + "velocity tracking: no decision of a running episode"
    return line + (
        f"velocity tracking |achieved - commanded| mean {timing['tracking_err_u_per_s']:.2f} u/s "
        f"(p95 {timing['tracking_err_p95']:.2f}; the kinematic lag alone: "
        f"{timing['kinematic_tracking_err_u_per_s']:.2f})"
    )


def interventions_table(counts: dict[str, np.ndarray]) -> str:
    """Lines under the metric table: mean overrides per episode, by rule, over the episodes whose
    decision logs are here (NaN: not here)."""
    k = len(counts["total"])
    if not k:
        return "safety interventions (flightlink): no finished episode"
    logged = np.isfinite(counts["total"])
    if not logged.any():
        return "safety interventions (flightlink): no decision log of the finished episodes here"
    parts = [f"{name} {v[logged].mean():.1f}" for name, v in sorted(counts.items()) if name != "total"]
    return (
        f"safety interventions (flightlink, per episode, all vehicles): {counts['total'][logged].mean():.1f}"
        + (f"  ({', '.join(parts)})" if parts else "")
        + (f", over the {logged.sum()} of {k} episodes whose logs are here" if logged.sum() < k else "")
        + "; kinematic: none (no safety layer)"
    )
