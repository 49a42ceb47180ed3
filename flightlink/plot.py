"""``flightlink plot RUN_DIR``: one picture of a flight, from its decision log and its tlog.

Every time axis is the vehicle's clock (seconds since the autopilot booted), the clock the
decisions are scheduled on, so the tlog's LOCAL_POSITION_NED (``time_boot_ms``) and the
decisions (``t_s``) line up. Panels:

* top view (world ENU, u): the track flown (the tlog's LOCAL_POSITION_NED through the run's
  origin and ``unit_m``), start and end, the geofence (the world box shrunk by
  ``safety.fence_margin_u``), and the buildings and hubs of the world snapshots the run heard
  (its ``world`` events; a log without them shows none);
* commanded velocity (each decision's ``vel_enu``, held for one period) against the achieved
  one (LOCAL_POSITION_NED's), x, y and z in u/s; decisions outside the ``running`` phase
  (staging, holds) are shaded;
* safety interventions: cumulative count per rule (the decisions' ``overrides``).

Without a tlog (``link.tlog: false``) the track is the decisions' ``pos_enu`` and there is no
achieved velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flightlink.errors import FlightlinkError
from flightlink.frames import Frames, NedM
from flightlink.log import DECISIONS, TLOG, read_log
from uavlds.config import WorldConfig, config_from_dict


@dataclass
class Flight:
    """What one run folder says about its flight, in world ENU units and vehicle seconds."""

    vehicle_id: int
    world: WorldConfig
    fence_margin_u: float
    t_s: np.ndarray
    """(D,) vehicle time of each decision."""
    commanded: np.ndarray
    """(D, 3) the velocity each decision commanded, u/s (zero for a hold)."""
    phases: list[str]
    overrides: list[list[str]]
    """The safety rules that changed each decision's move."""
    track_t_s: np.ndarray
    """(T,) vehicle time of each position sample."""
    track: np.ndarray
    """(T, 3) position, u."""
    achieved: np.ndarray | None
    """(T, 3) velocity, u/s; None without a tlog."""
    buildings: list[tuple[float, ...]] = field(default_factory=list)
    """(x_min, y_min, z_min, x_max, y_max, z_max) of every building the run's worlds had."""
    hubs: list[tuple[tuple[float, ...], ...]] = field(default_factory=list)
    """(big hub, small hub) positions of each distinct world heard."""

    def interventions(self) -> dict[str, np.ndarray]:
        """Rule -> (D,) cumulative count of its interventions at each decision."""
        rules = sorted({r for o in self.overrides for r in o})
        return {r: np.cumsum([o.count(r) for o in self.overrides]) for r in rules}


def load_flight(run: str | Path) -> Flight:
    """Read a flightlink run folder (``decisions.jsonl`` + ``mavlink.tlog``); one-line errors."""
    run = Path(run)
    if not (run / DECISIONS).is_file():
        raise FlightlinkError(f"{run}: not a flightlink run folder (no {DECISIONS})")
    header, records = read_log(run)
    decisions = [r for r in records if r.get("kind") == "decision"]
    if not decisions:
        raise FlightlinkError(
            f"{run}: no decisions in this run (the flight ended before its first decision period)"
        )
    world = config_from_dict(header["world"])
    cfg = header["config"]
    frames = Frames(world.unit_m, tuple(cfg["origin_enu_u"]))
    buildings: list[tuple[float, ...]] = []
    hubs: list[tuple[tuple[float, ...], ...]] = []
    for rec in records:
        if rec.get("kind") == "event" and rec.get("what") == "world":
            buildings += [tuple(b) for b in rec["buildings"] if tuple(b) not in buildings]
            if tuple(map(tuple, rec["hubs"])) not in hubs:
                hubs.append(tuple(map(tuple, rec["hubs"])))
    t_s = np.array([d["t_s"] for d in decisions], np.float64)
    commanded = np.array([d.get("vel_enu", (0.0, 0.0, 0.0)) for d in decisions], np.float64).reshape(-1, 3)
    if (run / TLOG).is_file():
        track_t, track, achieved = _tlog_track(run / TLOG, frames)
    else:
        have = [d for d in decisions if d.get("pos_enu") is not None]
        track_t = np.array([d["t_s"] for d in have], np.float64)
        track = np.array([d["pos_enu"] for d in have], np.float64).reshape(-1, 3)
        achieved = None
    return Flight(
        vehicle_id=int(header["vehicle_id"]),
        world=world,
        fence_margin_u=float(cfg["safety"]["fence_margin_u"]),
        t_s=t_s,
        commanded=commanded,
        phases=[str(d.get("phase")) for d in decisions],
        overrides=[list(d.get("overrides") or ()) for d in decisions],
        track_t_s=track_t,
        track=track,
        achieved=achieved,
        buildings=buildings,
        hubs=hubs,
    )


def _tlog_track(path: Path, frames: Frames) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(time s, position u, velocity u/s) of the tlog's finite LOCAL_POSITION_NED samples, ENU."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    t, pos, vel = [], [], []
    try:
        while (msg := conn.recv_match(type="LOCAL_POSITION_NED")) is not None:
            values = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
            if not all(np.isfinite(values)):
                continue
            t.append(msg.time_boot_ms / 1000.0)
            pos.append(frames.pos_to_enu(NedM(msg.x, msg.y, msg.z)).array())
            vel.append(frames.vel_to_enu(NedM(msg.vx, msg.vy, msg.vz)).array())
    finally:
        conn.close()
    as_xyz = np.array(pos + vel, np.float64).reshape(2, -1, 3)  # (position, velocity) x (T, 3)
    return np.array(t, np.float64), as_xyz[0], as_xyz[1]


RULE_COLORS = {
    "geofence": "tab:orange",
    "separation": "tab:red",
    "keepout": "tab:brown",
    "accel": "tab:blue",
    "speed": "tab:purple",
}
"""Colours of the safety rules that often fire; others take matplotlib's next colour."""


def plot_flight(flight: Flight, out: str | Path) -> Path:
    """Draw ``flight`` into one PNG at ``out`` (folders made as needed); returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    fig = plt.figure(figsize=(14, 8.5))
    grid = fig.add_gridspec(4, 2, width_ratios=(1, 1.35), hspace=0.35, wspace=0.2)
    top = fig.add_subplot(grid[:, 0])
    axes = [fig.add_subplot(grid[k, 1]) for k in range(4)]
    for ax in axes[1:]:
        ax.sharex(axes[0])

    h, m = flight.world.half_extent_u, flight.fence_margin_u
    top.add_patch(Rectangle((-h, -h), 2 * h, 2 * h, fill=False, ec="0.3", lw=1.2, label="world walls"))
    top.add_patch(
        Rectangle(
            (-h + m, -h + m),
            2 * (h - m),
            2 * (h - m),
            fill=False,
            ec="0.5",
            ls="--",
            lw=0.8,
            label="geofence",
        )
    )
    for k, b in enumerate(flight.buildings):
        top.add_patch(
            Rectangle(
                (b[0], b[1]),
                b[3] - b[0],
                b[4] - b[1],
                color="0.6",
                zorder=1,
                label="building" if k == 0 else None,
            )
        )
    for k, (big, small) in enumerate(flight.hubs):
        top.scatter(
            *big[:2], marker="s", s=160, fc="none", ec="darkred", lw=2, label="big hub" if k == 0 else None
        )
        top.scatter(
            *small[:2],
            marker="s",
            s=160,
            fc="none",
            ec="darkgreen",
            lw=2,
            label="small hub" if k == 0 else None,
        )
    if len(flight.track):
        top.plot(flight.track[:, 0], flight.track[:, 1], color="tab:blue", lw=0.9, label="track flown")
        top.scatter(*flight.track[0, :2], marker="o", color="k", zorder=5, label="start")
        top.scatter(*flight.track[-1, :2], marker="x", color="k", s=60, zorder=5, label="end")
    top.set(
        xlim=(-h - 0.5, h + 0.5),
        ylim=(-h - 0.5, h + 0.5),
        aspect="equal",
        xlabel="x east (u)",
        ylabel="y north (u)",
        title=f"vehicle {flight.vehicle_id}: top view"
        + ("" if flight.buildings or flight.hubs else " (no world heard: no buildings or hubs)"),
    )
    top.legend(loc="upper center", bbox_to_anchor=(0.5, -0.11), ncols=4, fontsize=7)  # off the map

    held = [p != "running" for p in flight.phases]
    for k, (ax, name) in enumerate(zip(axes[:3], ("x east", "y north", "z up"))):
        ax.step(
            flight.t_s, flight.commanded[:, k], where="post", color="tab:orange", lw=1.0, label="commanded"
        )
        if flight.achieved is not None:
            ax.plot(flight.track_t_s, flight.achieved[:, k], color="tab:blue", lw=0.8, label="achieved")
        _shade(ax, flight.t_s, held)
        ax.set_ylabel(f"v {name}\n(u/s)", fontsize=8)
        ax.tick_params(labelbottom=False)
    axes[0].legend(loc="upper right", fontsize=7, ncols=3)
    axes[0].set_title("velocity (shaded: not running: staging or holding)", fontsize=9)

    rules = flight.interventions()
    for rule, counts in rules.items():
        axes[3].step(
            flight.t_s, counts, where="post", color=RULE_COLORS.get(rule), label=f"{rule} ({counts[-1]})"
        )
    if rules:
        axes[3].legend(loc="upper left", fontsize=7, ncols=3)
    else:
        axes[3].text(0.5, 0.5, "no safety intervention", transform=axes[3].transAxes, ha="center")
    axes[3].set(xlabel="vehicle time (s)", ylabel="safety\ninterventions")
    axes[3].yaxis.label.set_size(8)

    out = Path(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110, bbox_inches="tight")
    except OSError as exc:
        raise FlightlinkError(f"--out {out}: cannot write the picture ({exc.strerror})") from None
    finally:
        plt.close(fig)
    return out


def _shade(ax: Any, t_s: np.ndarray, held: list[bool]) -> None:
    """Grey spans over each run of decisions whose ``held`` is true (a decision lasts until the next)."""
    h = np.asarray(held, bool)
    end = np.append(t_s[1:], t_s[-1])
    starts = np.flatnonzero(h & ~np.r_[False, h[:-1]])
    stops = np.flatnonzero(h & ~np.r_[h[1:], False])
    for a, b in zip(starts, stops):
        ax.axvspan(t_s[a], end[b], color="0.9", lw=0, zorder=0)
