"""Where the big boxes go in a ``sim-bridge eval`` study, from its decision logs.

A big box needs two UAVs: the first attaches to the waiting box (the lone holder, free to fly
up to 5 u from it), the second must come within the attach radius of the box's centre (the
lift). From the cargo each vehicle logs, this script replays the attaches, lifts and releases
(as the world's rules), and follows every *approach* decision: a free vehicle within ``--near``
u of the waiting big box while another vehicle holds it alone. Per episode it prints, beside
the kinematic run's attaches, lifts and releases (replayed here: the same worlds and draws):
the approach decisions; how many of them the safety layer changed, and by which rule; the
separation refusals of a move that would have ended within the attach radius, and those with
the holder within 1 u; the median distance to the holder at those refusals; how far the
flown move of one decision period missed the commanded one (u, from the logged positions);
the closest any approacher came to the box centre; and the separation interventions within
``--near`` u of a big box or a big-box holder against all of them.

python reports/fidelity/bigbox.py out/fidelity/px4-paper-maac
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

import numpy as np

from uavlds.layout import ACTION_DIRECTIONS, CARGO_BIG, CARGO_NONE, ObservationLayout

LAYOUT = ObservationLayout(5).slices


def cargo_of(onehot: list[float]) -> int:
    """Cargo code from an observation's (none, small, big) one-hot."""
    return int(np.argmax(onehot))


def vehicle_decisions(log: Path, t0: float, t1: float) -> list[dict]:
    """The running decisions of one vehicle's log within the episode window [t0, t1] s."""
    out = []
    for line in log.read_text().splitlines():
        try:
            r = json.loads(line)
        except json.JSONDecodeError:
            continue
        if (
            r.get("kind") == "decision"
            and r.get("phase") == "running"
            and "obs" in r
            and t0 <= r["t_s"] <= t1
        ):
            out.append(r)
    return out


def attach_events(decisions: list[list[dict]]) -> list[tuple[float, int, str]]:
    """Each attach and release of the waiting big box, in time order: (vehicle s, vehicle,
    "first", "lift" or "release").

    As the world's rules: one big box waits at a time; a free vehicle reaching it is its first
    holder while none holds it, else lifts it with that holder; a first holder that becomes
    free again released it (strayed too far)."""
    changes = []
    for v, rows in enumerate(decisions):
        cargo = [cargo_of(r["obs"][LAYOUT["ins_cargo"]]) for r in rows]
        changes += [(rows[k]["t_s"], v, b) for k, (a, b) in enumerate(zip(cargo, cargo[1:]), 1) if a != b]
    events, lone = [], None
    for t, v, cargo in sorted(changes):
        if v == lone and cargo != CARGO_BIG:
            events.append((t, v, "release"))
            lone = None
        elif cargo == CARGO_BIG:
            events.append((t, v, "first" if lone is None else "lift"))
            lone = v if lone is None else None
    return events


def lone_holder(events: list[tuple[float, int, str]], t: float) -> int | None:
    """The vehicle holding the waiting big box alone at vehicle time ``t``, if any."""
    lone = None
    for at, v, kind in events:
        if at > t:
            break
        lone = v if kind == "first" else None
    return lone


def kinematic_events(bundle: Path, world: dict, episodes: int, seed: int) -> np.ndarray:
    """First attaches, lifts and releases of each kinematic episode: (episodes, 3), the worlds
    and draws of ``sim-bridge eval``'s kinematic run (:func:`uavlds.evaluation.evaluate`, one
    world per episode)."""
    from policy_export.bundle import load_bundle
    from uavlds.config import config_from_dict
    from uavlds.env import VectorEnv
    from uavlds.evaluation import episode_seeds

    config = config_from_dict(world)
    policy, env = load_bundle(bundle), VectorEnv(episodes, config, seed=seed)
    rows = np.arange(episodes, dtype=np.int64)
    env.world.reset_rows(rows, episode_seeds(seed, episodes))
    obs, counts, running = env.world.observe(), np.zeros((episodes, 3), np.int64), np.ones(episodes, bool)
    while running.any():
        obs, _, term, trunc, info = env.step(policy.act(obs))
        ev = np.stack([info["events"][n] for n in ("big_first_attach", "big_lift", "single_release")], -1)
        counts[running] += ev[running]
        running &= ~(term | trunc)
    return counts


def episode_summary(decisions: list[list[dict]], near_u: float, attach_u: float, dt_s: float) -> dict:
    """Counts of one episode from each vehicle's running decisions (see the module docstring)."""
    events = attach_events(decisions)
    c: Counter = Counter(kind for _, _, kind in events)
    c["holder within 1 u at separation"] = 0
    closest, gaps, miss = [], [], []
    for me, rows in enumerate(decisions):
        for r, nxt in zip(rows, rows[1:] + [None]):
            obs = np.asarray(r["obs"], np.float64)
            pos, box = obs[LAYOUT["ins_pos"]], obs[LAYOUT["box_pos"]][:3]
            peers = obs[LAYOUT["peers"]].reshape(-1, 7)
            ids = [j for j in range(len(decisions)) if j != me]
            holding = [peers[k, :3] for k, j in enumerate(ids) if cargo_of(peers[k, 4:]) == CARGO_BIG]
            hit = r.get("overrides") or []
            present = bool(np.any(box != 0.0))
            near_box = present and np.linalg.norm(pos - box) <= near_u
            if "separation" in hit:
                c["separation"] += 1
                if near_box or any(np.linalg.norm(q - pos) <= near_u for q in holding):
                    c["separation near a big box or holder"] += 1
            lone = lone_holder(events, r["t_s"])
            own = cargo_of(obs[LAYOUT["ins_cargo"]])
            if own != CARGO_NONE or lone is None or lone == me or not near_box:
                continue
            c["approach decisions"] += 1
            closest.append(float(np.linalg.norm(pos - box)))
            for name in set(hit):
                c[f"approach {name}"] += 1
            c["approach changed"] += bool(hit)
            if nxt is not None and nxt["t_s"] - r["t_s"] < 1.5 * dt_s:  # flown against commanded move
                flown = np.asarray(nxt["obs"])[LAYOUT["ins_pos"]] - pos
                miss.append(float(np.linalg.norm(flown - np.asarray(r["vel_enu"]) * dt_s)))
            if "separation" in hit:
                gaps.append(float(np.linalg.norm(peers[ids.index(lone), :3] - pos)))
                c["holder within 1 u at separation"] += gaps[-1] < 1.0
                want = ACTION_DIRECTIONS[r["action"]] if "action" in r else np.zeros(3)
                if np.linalg.norm(pos + want * dt_s - box) <= attach_u:
                    c["separation refused a move into the attach radius"] += 1
    out = dict(c)
    out["closest to the box (u)"] = round(min(closest), 2) if closest else None
    out["approach: flown - commanded move (u, mean)"] = round(float(np.mean(miss)), 3) if miss else None
    out["holder distance at separation (u, median)"] = round(float(np.median(gaps)), 2) if gaps else None
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path, help="the study's --out (episodes/, logs/, metrics.json)")
    p.add_argument(
        "--near", type=float, default=1.5, help="distance to a big box or holder counted as near it (u)"
    )
    args = p.parse_args()
    metrics = json.loads((args.out / "metrics.json").read_text())
    world = metrics["world"]
    airframe = metrics["airframe"]
    kinematic = metrics["per_episode"]["kinematic"]["big_delivered"]
    flown = metrics["per_episode"][airframe]
    kin = kinematic_events(Path(metrics["bundle"]), world, metrics["episodes_asked"], metrics["seed"])
    for i, path in enumerate(sorted(args.out.glob("episodes/*.json"))):
        rec = json.loads(path.read_text())
        t0, t1 = rec["window_s"]
        logs = sorted((args.out / "logs").glob(f"{rec['fleet']}-v*/decisions.jsonl"))
        rows = [vehicle_decisions(log, t0, t1) for log in logs]
        s = episode_summary(rows, args.near, world["attach_radius_u"], world["dt_s"])
        print(
            json.dumps(
                {
                    "episode": rec["episode"],
                    "big delivered kinematic": kinematic[i] if i < len(kinematic) else None,
                    "big delivered flight": flown["big_delivered"][i],
                    "pair drops flight": flown["pair_drops"][i],
                    "kinematic first/lift/release": kin[i].tolist(),
                    **s,
                }
            )
        )


if __name__ == "__main__":
    main()
