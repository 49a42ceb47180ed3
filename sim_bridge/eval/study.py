"""A study's finished episodes on disk: what lets ``sim-bridge eval --resume`` continue a run.

Under ``--out``:

- ``study.json``: what the study asks (the bundle's manifest hash, airframe, seed,
  episodes, world, the ``--flightlink-config`` text, the autopilot's tuning), and one entry per part flown (its first
  episode, fleet name, speed asked, wall time, load average, problems). A resumed run must
  ask the same study, else it is refused.
- ``episodes/NNN.json`` and ``episodes/NNN.npz`` per finished flown episode: its metrics
  (the world server's episode record), its window of vehicle time, the fleet name of the part
  that flew it (its flightlinks' log folders are ``logs/<fleet>-v<i>-<time>/``, their console
  output ``logs/<fleet>-flightlink-v<i>.out``), its clock
  figures, and its (T, N, 3) true-position track. Each is written atomically (a temporary
  file, then a rename) when the episode ends, so a run stopped at any moment leaves only
  whole episodes.

The flown episodes are always 0 .. n-1: a part starts at the first episode not finished.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from sim_bridge.eval.children import EvalError

STUDY = "study.json"
EPISODES = "episodes"


class Study:
    """The finished episodes of one study in ``out`` (``identity``: what the study asks)."""

    def __init__(self, out: Path, identity: dict[str, Any]) -> None:
        self.out, self.identity = out, identity
        self.dir = out / EPISODES
        self.parts: list[dict[str, Any]] = []

    def open(self, resume: bool) -> int:
        """Start the study afresh, or (``resume``) keep what an earlier run of it finished.

        Returns the first episode still to fly. Raises :class:`EvalError` when ``out`` holds
        another study."""
        path = self.out / STUDY
        if resume and path.exists():
            old = json.loads(path.read_text())
            for key, value in self.identity.items():
                if old["identity"].get(key) != value:
                    raise EvalError(
                        f"--resume: {self.out} holds a study with another {key} "
                        f"({_short(old['identity'].get(key))}, asked {_short(value)}); "
                        "ask the same study, or choose another --out"
                    )
            self.parts = old["parts"]
            return len(self.records())
        shutil.rmtree(self.dir, ignore_errors=True)
        self.parts = []
        self._write_study()
        return 0

    def save_episode(self, k: int, record: dict[str, Any], track: np.ndarray) -> None:
        """Write episode ``k`` (its record, then its track), each atomically."""
        self.dir.mkdir(parents=True, exist_ok=True)
        tmp = self.dir / f".{k:03d}.npz"
        np.savez_compressed(tmp, track=track)
        os.replace(tmp, self.dir / f"{k:03d}.npz")
        _write_atomic(self.dir / f"{k:03d}.json", json.dumps({"episode": k, **record}, allow_nan=False))

    def end_part(self, part: dict[str, Any]) -> None:
        """Record one part's run (first episode, fleet, wall time, problems)."""
        self.parts.append(part)
        self._write_study()

    def records(self) -> list[dict[str, Any]]:
        """The finished episodes' records, 0 .. n-1 (a gap ends the list: later ones are flown again)."""
        records = []
        while (self.dir / f"{len(records):03d}.json").exists() and (
            self.dir / f"{len(records):03d}.npz"
        ).exists():
            records.append(json.loads((self.dir / f"{len(records):03d}.json").read_text()))
        return records

    def track(self, k: int) -> np.ndarray:
        """(T, N, 3) true positions of finished episode ``k`` (ENU, u)."""
        with np.load(self.dir / f"{k:03d}.npz") as f:
            return f["track"]

    def _write_study(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        doc = {"identity": self.identity, "parts": self.parts}
        _write_atomic(self.out / STUDY, json.dumps(doc, indent=1, allow_nan=False))

    def fleets(self) -> set[str]:
        """The fleet names of the parts whose finished episodes are kept (their logs count)."""
        return {r["fleet"] for r in self.records()}


def identity(args: Any, bundle: Path, world: dict[str, Any]) -> dict[str, Any]:
    """What a study asks: a run resumed with any of these changed would not continue it."""
    config = Path(args.flightlink_config).read_text() if args.flightlink_config else None
    ident = {
        "manifest_sha256": hashlib.sha256((bundle / "manifest.json").read_bytes()).hexdigest(),
        "airframe": args.airframe,
        "seed": args.seed,
        "episodes": args.episodes,
        "world": world,
        "flightlink_config": config,
    }
    tuning = sitl_tuning(args)
    if tuning not in (None, "stock"):  # studies flown before the tuning existed flew stock
        ident["autopilot_tuning"] = tuning
    return ident


def sitl_tuning(args: Any) -> str | None:
    """The SITL autopilot's velocity-response tuning a run flies (None: no SITL autopilot)."""
    from sim_bridge.sitl import resolved_tuning

    if args.airframe == "jsbsim":
        return None
    return resolved_tuning("px4" if args.airframe == "px4" else "ardupilot", args.tuning)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text + "\n")
    os.replace(tmp, path)


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."
