"""The decision log and its offline replay.

Each run writes a folder ``<log_dir>/<fleet>-v<ID>-<UTC time>/`` with

* ``decisions.jsonl``: one JSON object per line. First a ``header`` (bundle, layout hash,
  vehicle, config, world), then one ``decision`` per decision period (vehicle time, phase,
  observation, logits, action, the safety layer's overrides, the velocity and setpoint sent,
  the peers' ages, the decision latency), ``event`` lines (link lost, mode taken, exit) and a
  closing ``summary`` with every counter. Lines are flushed as written, so a killed process
  leaves a readable log.
* ``mavlink.tlog``: the MAVLink traffic in both directions (8-byte big-endian microsecond
  timestamp + the raw packet, as MAVProxy writes it; ``mavlogdump.py`` reads it).

Floats are written as the float32 values the model saw (a float32 converts to a Python float
exactly and JSON round-trips it), so :func:`replay` feeds the model bit-identical inputs.
"""

from __future__ import annotations

import datetime as dt
import json
import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from flightlink.errors import FlightlinkError

log = logging.getLogger(__name__)

LOG_VERSION = 1
DECISIONS = "decisions.jsonl"
TLOG = "mavlink.tlog"


def run_dir(log_dir: str | Path, fleet: str, vehicle_id: int) -> Path:
    """A fresh folder for this run's logs."""
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%dT%H%M%S.%f")
    path = Path(log_dir) / f"{fleet}-v{vehicle_id}-{stamp}"
    try:
        path.mkdir(parents=True, exist_ok=False)
    except OSError as exc:
        raise FlightlinkError(f"log_dir: cannot create {path} ({exc.strerror})") from None
    return path


class DecisionLog:
    """Writer of ``decisions.jsonl`` (thread-safe, one flushed line per record)."""

    def __init__(self, path: Path, header: dict[str, Any]) -> None:
        self.path = path
        self._f: TextIO | None = open(path, "w")  # noqa: SIM115 - kept open for the run
        self._lock = threading.Lock()
        self.write({"kind": "header", "version": LOG_VERSION, **header})

    def write(self, record: dict[str, Any]) -> None:
        line = json.dumps(record, separators=(",", ":"), allow_nan=True, default=_plain)
        with self._lock:
            if self._f is not None:
                self._f.write(line + "\n")
                self._f.flush()

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.close()
                self._f = None


def _plain(x: Any) -> Any:
    """JSON for numpy values."""
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def read_log(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(header, records) of a decision log (a ``decisions.jsonl`` file or its run folder).

    A truncated last line (the process was killed mid-write) is skipped.
    """
    path = Path(path)
    if path.is_dir():
        path = path / DECISIONS
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise FlightlinkError(f"{path}: cannot read the decision log ({exc.strerror})") from None
    records = []
    for i, line in enumerate(lines):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if i != len(lines) - 1:
                raise FlightlinkError(f"{path}:{i + 1}: not a decision log line") from None
    if not records or records[0].get("kind") != "header":
        raise FlightlinkError(f"{path}: not a flightlink decision log (no header line)")
    if records[0].get("version") != LOG_VERSION:
        raise FlightlinkError(
            f"{path}: log version {records[0].get('version')}, this flightlink reads {LOG_VERSION}"
        )
    return records[0], records[1:]


@dataclass
class ReplayReport:
    """What :func:`replay` found."""

    decisions: int = 0
    """Decision records where the policy ran."""
    differ: list[dict[str, Any]] = field(default_factory=list)
    """For each decision the model would take differently: seq, time, logged and replayed action."""
    max_logit_diff: float = 0.0
    """Largest absolute difference between logged and replayed logits."""
    held: dict[str, int] = field(default_factory=dict)
    """Decision records without a policy decision, by phase (e.g. ``no_world``, ``staging``)."""


def replay(log_path: str | Path, bundle: str | Path, vehicle_id: int | None = None) -> ReplayReport:
    """Run the logged observations through the bundle's model offline and compare the actions.

    Args:
        log_path: a decision log (file or run folder).
        bundle: the bundle to replay with (the one flown, or another to see where it would differ).
        vehicle_id: whose actor to use; default the logged vehicle's.
    """
    from flightlink.policy import Policy

    header, records = read_log(log_path)
    vid = header["vehicle_id"] if vehicle_id is None else vehicle_id
    policy = Policy(bundle, vid)
    if policy.layout_hash != header.get("layout_hash"):
        log.warning("replaying with a bundle of another layout than the one flown")
    report = ReplayReport()
    for rec in records:
        if rec.get("kind") != "decision":
            continue
        if rec.get("action") is None:
            phase = str(rec.get("phase"))
            report.held[phase] = report.held.get(phase, 0) + 1
            continue
        obs = np.asarray(rec["obs"], dtype=np.float32)
        if obs.shape != (policy.bundle.layout.size,):
            raise FlightlinkError(
                f"{log_path}: observation of {obs.size} floats, the bundle takes {policy.bundle.layout.size}"
            )
        d = policy.decide(obs, u=rec.get("u"))  # a sampled decision replays with its logged draw
        report.decisions += 1
        if rec.get("logits") is not None:
            diff = float(np.max(np.abs(d.logits - np.asarray(rec["logits"], np.float32))))
            report.max_logit_diff = max(report.max_logit_diff, diff)
        if d.action != rec["action"]:
            report.differ.append(
                {"seq": rec["seq"], "t_s": rec["t_s"], "logged": rec["action"], "replayed": d.action}
            )
    return report
