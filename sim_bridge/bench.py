"""``sim-bridge bench``: how fast the vehicles run, and how closely the airframe follows the model.

Three measurements:

1. **Real-time factor** with 1, 5 and 20 vehicles: vehicle seconds per wall second of one fleet
   run as fast as possible (one process, one core), and per CPU second of that process (what
   a dedicated core would give on a shared machine), every vehicle armed and hovering in GUIDED
   and streaming the telemetry an onboard client asks for (LOCAL_POSITION_NED, ATTITUDE and
   GLOBAL_POSITION_INT at 10 Hz, EXTENDED_SYS_STATE and the 9 DISTANCE_SENSOR rays at 2 Hz,
   HEARTBEAT) to a TCP client in another process that reads everything.
2. **Step response** to a 1 u position step (``unit_m`` metres north) from a hover: 10-90 %
   rise time, overshoot, and settling time into a 5 % band.
3. **Replay tracking**: one episode of the heuristic policy on the kinematic world is
   replayed, UAV by UAV, as position + velocity setpoints on the JSBSim airframe (after it has
   taken off to the spawn point); the deviation between airframe and kinematic trajectory at
   the decision times, in u, max and mean. It tells how far the airframes are from the
   kinematic model the policies are trained on.
"""

from __future__ import annotations

import json
import logging
import math
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sim_bridge.airframe import Airframe, Controller, ControllerGains, Setpoint
from sim_bridge.mavlink_vehicle import GUIDED, M
from sim_bridge.vehicles import Fleet, FleetConfig, enu_u_to_ned_m
from uavlds.config import WorldConfig
from uavlds.geodesy import GeoOrigin

log = logging.getLogger(__name__)

_DRAIN = """
import select, socket, sys
socks = [socket.create_connection(("127.0.0.1", int(p))) for p in sys.argv[1:]]
print("connected", flush=True)
while True:
    r, _, _ = select.select(socks, [], [], 1.0)
    for s in r:
        if not s.recv(1 << 16):
            sys.exit(0)
"""
"""A client in its own process that connects to every vehicle and reads (and drops) all it gets."""


@dataclass
class StepResponse:
    rise_s: float
    overshoot_pct: float
    settle_s: float
    t_s: np.ndarray | None = field(default=None, repr=False)
    """(T,) time since the step."""
    x_frac: np.ndarray | None = field(default=None, repr=False)
    """(T,) position in units of the step."""


def real_time_factor(n: int, sim_s: float = 20.0) -> tuple[float, float]:
    """(vehicle s per wall s, vehicle s per CPU s of this process) for ``n`` hovering, streaming vehicles.

    The second number is what one core would give if the machine were not shared.
    """
    fleet = Fleet(FleetConfig(n=n, speedup=0.0, base_port=0, ekf_ready_s=0.0))
    drain = subprocess.Popen(
        [sys.executable, "-c", _DRAIN, *map(str, fleet.ports)], stdout=subprocess.PIPE, text=True
    )
    try:
        drain.stdout.readline()  # connected
        fleet.step()  # accept the clients
        for v in fleet.vehicles:
            v.set_mode(GUIDED)
            v.arm()
            v.takeoff(3.0)
            for mid, hz in (
                (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10),
                (M.MAVLINK_MSG_ID_ATTITUDE, 10),
                (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10),
                (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2),
                (M.MAVLINK_MSG_ID_DISTANCE_SENSOR, 2),
            ):
                v.set_interval(mid, 1.0 / hz)
        fleet.run(2.0)  # lift off before timing
        t0, c0, s0 = time.perf_counter(), time.process_time(), fleet.time_s
        fleet.run(sim_s)
        sim = fleet.time_s - s0
        return sim / (time.perf_counter() - t0), sim / (time.process_time() - c0)
    finally:
        drain.terminate()
        drain.wait(5)
        fleet.close()


def _hover(af: Airframe, ctl: Controller, target_ned: tuple[float, float, float], seconds: float) -> None:
    dt = af.dt_s * 5
    for _ in range(int(seconds / dt)):
        af.read()
        ctl.update(af, Setpoint(pos_ned_m=target_ned), dt)
        for _ in range(5):
            af.step()


def step_response(unit_m: float = 2.0) -> StepResponse:
    """1 u step north from a 5 m hover, position setpoint, 20 s."""
    af, ctl = Airframe(GeoOrigin()), Controller()
    ctl.reset(0.0)
    _hover(af, ctl, (0.0, 0.0, -5.0), 10.0)
    dt, trace = af.dt_s * 5, []
    for k in range(int(20.0 / dt)):
        af.read()
        trace.append((k * dt, af.state.pos_ned_m[0]))
        ctl.update(af, Setpoint(pos_ned_m=(unit_m, 0.0, -5.0)), dt)
        for _ in range(5):
            af.step()
    t = np.array([p[0] for p in trace])
    x = np.array([p[1] for p in trace]) / unit_m  # in units of the step
    rise = t[np.argmax(x >= 0.9)] - t[np.argmax(x >= 0.1)]
    outside = np.flatnonzero(np.abs(x - 1.0) > 0.05)
    settle = (
        t[outside[-1] + 1]
        if len(outside) and outside[-1] + 1 < len(t)
        else (0.0 if not len(outside) else math.inf)
    )
    return StepResponse(float(rise), float(max(0.0, x.max() - 1.0) * 100), float(settle), t, x)


def heuristic_trajectory(config: WorldConfig, seed: int = 0) -> np.ndarray:
    """(T + 1, N, 3) ENU positions (u) of one heuristic episode on the kinematic world."""
    from uavlds.heuristic import HeuristicPolicy
    from uavlds.world import World

    world = World(config, n_envs=1, seed=seed)
    policy = HeuristicPolicy(world)
    traj = [world.state.pos[0].copy()]
    for _ in range(config.episode_steps):
        res = world.step(policy.act())
        traj.append(world.state.pos[0].copy())
        if res.terminated[0] or res.truncated[0]:
            break
    return np.array(traj)


def replay_tracking(
    config: WorldConfig, seed: int = 0, max_steps: int | None = None, gains: ControllerGains | None = None
) -> dict[str, float]:
    """Deviation (u) of the airframe from the heuristic's kinematic trajectory, replayed as setpoints.

    ``gains`` default to ArduPilot's (e.g. WPNAV_SPEED_DN 1.5 m/s, slower than the model's 2 m/s).
    """
    traj = heuristic_trajectory(config, seed)
    if max_steps is not None:
        traj = traj[: max_steps + 1]
    u, dt_env = config.unit_m, config.dt_s
    devs = []
    for i in range(traj.shape[1]):
        start = traj[0, i]
        af = Airframe(GeoOrigin(), enu_u_to_ned_m((start[0], start[1], 0.0), u))
        ctl = Controller(gains=gains or ControllerGains())
        ctl.reset(0.0)
        _hover(af, ctl, enu_u_to_ned_m(start, u), 12.0)  # staging: take off to the spawn point
        dt = af.dt_s * 5
        ticks = round(dt_env / dt)
        for k in range(len(traj) - 1):
            a, b = traj[k, i], traj[k + 1, i]
            vel = enu_u_to_ned_m((b - a) / dt_env, u)
            for j in range(ticks):
                af.read()
                p = a + (b - a) * (j / ticks)
                ctl.update(af, Setpoint(pos_ned_m=enu_u_to_ned_m(p, u), vel_ned_mps=vel), dt)
                for _ in range(5):
                    af.step()
            af.read()
            devs.append((np.array(af.state.pos_ned_m) - np.array(enu_u_to_ned_m(b, u))) / u)
    d = np.array(devs)  # (steps * uavs, 3) NED error in u
    norm, xy, z = np.linalg.norm(d, axis=1), np.linalg.norm(d[:, :2], axis=1), np.abs(d[:, 2])
    return {
        "max": float(norm.max()),
        "mean": float(norm.mean()),
        "max_xy": float(xy.max()),
        "max_z": float(z.max()),
        "steps": int(len(traj) - 1),
        "uavs": int(traj.shape[1]),
        "deviation_u": norm.reshape(traj.shape[1], -1),
    }


def run_bench(counts: tuple[int, ...] = (1, 5, 20), sim_s: float = 20.0, progress: bool = True) -> dict:
    """Every measurement; the JSON document of ``sim-bridge bench --json``."""
    from tqdm import tqdm

    config = WorldConfig()
    out: dict = {"real_time_factor": {}, "real_time_factor_cpu": {}}
    bar = tqdm(total=len(counts) + 2, desc="bench", unit="part", disable=not progress, leave=False)
    for n in counts:
        wall, cpu = real_time_factor(n, sim_s)
        out["real_time_factor"][str(n)] = round(wall, 2)
        out["real_time_factor_cpu"][str(n)] = round(cpu, 2)
        bar.update(1)
    out["load_average_1min"] = round(os.getloadavg()[0], 2)
    out["cpus"] = os.cpu_count()
    sr = step_response(config.unit_m)
    traces = {"step": sr}
    out["step_response"] = {
        "rise_s": round(sr.rise_s, 3),
        "overshoot_pct": round(sr.overshoot_pct, 2),
        "settle_s": round(sr.settle_s, 3),
    }
    bar.update(1)
    rt = replay_tracking(config)
    traces["replay_deviation_u"] = rt.pop("deviation_u")
    out["replay_tracking_u"] = {k: round(rt[k], 4) for k in ("max", "mean", "max_xy", "max_z")}
    out["replay"] = {"steps": rt["steps"], "uavs": rt["uavs"], "dt_s": config.dt_s, "unit_m": config.unit_m}
    bar.update(1)
    bar.close()
    out["_traces"] = traces
    return out


def plot_bench(res: dict, path: str | Path) -> None:
    """Step response and replay deviation over the episode, as one PNG (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tr = res["_traces"]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    sr = tr["step"]
    a.plot(sr.t_s, sr.x_frac, label="airframe")
    a.axhline(1.0, color="k", lw=0.8)
    a.axhspan(0.95, 1.05, color="g", alpha=0.15, label="5 % band")
    a.set(xlabel="time since the step (s)", ylabel="position / step", title="1 u position step")
    a.legend()
    dev = tr["replay_deviation_u"]
    t = np.arange(1, dev.shape[1] + 1) * res["replay"]["dt_s"]
    for i, d in enumerate(dev):
        b.plot(t, d, lw=0.8, label=f"UAV {i}")
    b.set(xlabel="episode time (s)", ylabel="deviation (u)", title="heuristic trajectory replayed")
    b.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def format_bench(res: dict) -> str:
    rtf = res["real_time_factor"]
    sr, rt = res["step_response"], res["replay_tracking_u"]
    cpu = res["real_time_factor_cpu"]
    lines = [
        "real-time factor, one process, hovering + streaming to a client "
        f"(load average {res['load_average_1min']} on {res['cpus']} CPUs):",
        "  vehicles   per wall second   per CPU second of the fleet process",
        *[f"  {n:>8}   {v:14.1f}x   {cpu[n]:14.1f}x" for n, v in rtf.items()],
        f"step response, 1 u ({res['replay']['unit_m']} m) position step from hover:",
        f"  rise (10-90 %) {sr['rise_s']:.2f} s   overshoot {sr['overshoot_pct']:.1f} %   settle (5 %) {sr['settle_s']:.2f} s",
        f"heuristic trajectory replayed as setpoints ({res['replay']['uavs']} UAVs x {res['replay']['steps']} steps):",
        f"  deviation max {rt['max']:.3f} u   mean {rt['mean']:.3f} u   "
        f"(max horizontal {rt['max_xy']:.3f} u, vertical {rt['max_z']:.3f} u)",
    ]
    return "\n".join(lines)


def main_bench(json_out: bool, counts: tuple[int, ...], sim_s: float, plot: str | None = None) -> int:
    res = run_bench(counts, sim_s, progress=sys.stderr.isatty())
    print(format_bench(res))
    if plot:
        plot_bench(res, plot)
        print(f"plot: {plot}")
    if json_out:
        res.pop("_traces")
        print(json.dumps(res, separators=(",", ":")))
    return 0
