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
the closest any approacher came to the box centre; the separation interventions within
``--near`` u of a big box or a big-box holder against all of them; and each vehicle's offset
between the position flightlink flies by and the one the world's rules judge (see
:func:`position_bias`). Last, the lifts per approach decision by that offset.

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


def kinematic_events(bundle: Path, world: dict, episodes: int, seed: int, near_u: float) -> np.ndarray:
    """Per kinematic episode: first attaches, lifts, releases, approach decisions and the mean
    miss of an approach's flown move against the commanded one (u): (episodes, 5). The worlds
    and draws of ``sim-bridge eval``'s kinematic run (:func:`uavlds.evaluation.evaluate`, one
    world per episode)."""
    from policy_export.bundle import load_bundle
    from uavlds.config import config_from_dict
    from uavlds.env import VectorEnv
    from uavlds.evaluation import episode_seeds

    config = config_from_dict(world)
    policy, env = load_bundle(bundle), VectorEnv(episodes, config, seed=seed)
    env.world.reset_rows(np.arange(episodes, dtype=np.int64), episode_seeds(seed, episodes))
    obs, running = env.world.observe(), np.ones(episodes, bool)
    counts, miss = np.zeros((episodes, 4)), np.zeros(episodes)
    while running.any():
        st = env.world.state
        near = np.linalg.norm(st.pos - st.big_box[:, None], axis=-1) <= near_u  # (E, N)
        free = (st.cargo == CARGO_NONE) & (st.big_first >= 0)[:, None] & st.big_present[:, None]
        approach, before = near & free & running[:, None], st.pos.copy()
        actions = policy.act(obs)
        obs, _, term, trunc, info = env.step(actions)
        want = ACTION_DIRECTIONS[actions] * config.speed_u_per_s * config.dt_s
        miss += np.where(approach, np.linalg.norm(env.world.state.pos - before - want, axis=-1), 0.0).sum(1)
        counts[:, 3] += approach.sum(axis=1)
        ev = np.stack([info["events"][n] for n in ("big_first_attach", "big_lift", "single_release")], -1)
        counts[running, :3] += ev[running]
        running &= ~(term | trunc)
    return np.column_stack([counts, miss / np.maximum(counts[:, 3], 1)])


def episode_summary(decisions: list[list[dict]], near_u: float, attach_u: float, dt_s: float) -> dict:
    """Counts of one episode from each vehicle's running decisions (see the module docstring)."""
    events = attach_events(decisions)
    c: Counter = Counter(kind for _, _, kind in events)
    c["holder within 1 u at separation"] = 0
    closest, gaps, miss = [], [], []
    per_vehicle = [0] * len(decisions)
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
            per_vehicle[me] += 1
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
    out["approach decisions per vehicle"] = per_vehicle
    out["lifts per vehicle"] = [
        sum(w == v and k == "lift" for _, w, k in events) for v in range(len(decisions))
    ]
    out["closest to the box (u)"] = round(min(closest), 2) if closest else None
    out["approach: flown - commanded move (u, mean)"] = round(float(np.mean(miss)), 3) if miss else None
    out["holder distance at separation (u, median)"] = round(float(np.median(gaps)), 2) if gaps else None
    return out


def position_bias(rows: list[dict], track: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Mean offset of a vehicle's logged own position (flightlink's, from LOCAL_POSITION_NED) from
    the world server's (GLOBAL_POSITION_INT, the positions the rules judge): (3,) u, after the
    time shift (within +- 4 s) that fits best; ``track`` (T,) the world's positions, ``[t0, t1]``
    its window. The vehicle clocks of a part's vehicles start apart. A frame offset repeats
    over a part's episodes; an offset that changes from one to the next is the fit's noise."""
    t = np.array([r["t_s"] for r in rows])
    own = np.array([r["pos_enu"] for r in rows])
    step = (t1 - t0) / len(track)
    best, bias = np.inf, np.zeros(3)
    for shift in np.arange(-4.0, 4.01, 0.1):
        k = np.round((t + shift - t0) / step).astype(int)
        ok = (k >= 0) & (k < len(track))
        d = own[ok] - track[k[ok]]
        err = float(np.median(np.linalg.norm(d, axis=1))) if ok.any() else np.inf
        if err < best:
            best, bias = err, d.mean(axis=0)
    return bias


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
    kin = kinematic_events(
        Path(metrics["bundle"]), world, metrics["episodes_asked"], metrics["seed"], args.near
    )
    by_bias: list[tuple[float, int, int]] = []  # (|bias| u, approach decisions, lifts) per vehicle episode
    for i, path in enumerate(sorted(args.out.glob("episodes/*.json"))):
        rec = json.loads(path.read_text())
        t0, t1 = rec["window_s"]
        logs = sorted((args.out / "logs").glob(f"{rec['fleet']}-v*/decisions.jsonl"))
        rows = [vehicle_decisions(log, t0, t1) for log in logs]
        s = episode_summary(rows, args.near, world["attach_radius_u"], world["dt_s"])
        track = np.load(path.with_suffix(".npz"))["track"]
        bias = [position_bias(r, track[:, v], t0, t1) for v, r in enumerate(rows)]
        s["own position - world's, per vehicle (u)"] = [b.round(2).tolist() for b in bias]
        by_bias += zip(
            np.linalg.norm(bias, axis=1), s["approach decisions per vehicle"], s["lifts per vehicle"]
        )
        print(
            json.dumps(
                {
                    "episode": rec["episode"],
                    "big delivered kinematic": kinematic[i] if i < len(kinematic) else None,
                    "big delivered flight": flown["big_delivered"][i],
                    "pair drops flight": flown["pair_drops"][i],
                    "kinematic first/lift/release/approach decisions/miss (u)": kin[i].round(3).tolist(),
                    **s,
                }
            )
        )
    a = np.array(by_bias)
    for lo, hi in ((0.0, 0.2), (0.2, 0.35), (0.35, np.inf)):
        sel = (a[:, 0] >= lo) & (a[:, 0] < hi)
        lifts = int(a[sel, 2].sum())
        print(
            json.dumps(
                {
                    "own position offset (u)": f"{lo:g} to {hi:g}",
                    "vehicle episodes": int(sel.sum()),
                    "approach decisions": int(a[sel, 1].sum()),
                    "lifts": lifts,
                    "approach decisions per lift": round(a[sel, 1].sum() / lifts, 1) if lifts else None,
                }
            )
        )


if __name__ == "__main__":
    main()
