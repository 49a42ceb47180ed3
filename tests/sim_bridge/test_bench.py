"""The benchmark's parts on short runs (numbers are checked for sense, not speed)."""

from __future__ import annotations

import json
import math

import numpy as np

from sim_bridge.bench import format_bench, plot_bench, real_time_factor, replay_tracking, step_response
from uavlds.config import WorldConfig


def test_step_response_is_a_well_damped_step():
    sr = step_response(2.0)
    assert 0.3 < sr.rise_s < 5.0
    assert 0.0 <= sr.overshoot_pct < 20.0
    assert sr.rise_s < sr.settle_s < 10.0


def test_replay_tracking_short_episode():
    rt = replay_tracking(WorldConfig(), seed=0, max_steps=20)
    assert rt["steps"] == 20 and rt["uavs"] == 5
    assert 0.0 < rt["mean"] <= rt["max"] < 2.0
    assert max(rt["max_xy"], rt["max_z"]) <= rt["max"] + 1e-9
    assert rt["deviation_u"].shape == (5, 20) and rt["deviation_u"].max() == rt["max"]


def test_real_time_factor_report_and_plot(tmp_path):
    wall, cpu = real_time_factor(1, sim_s=2.0)
    assert wall > 0 and cpu > 0 and math.isfinite(wall)
    res = {
        "real_time_factor": {"1": wall},
        "real_time_factor_cpu": {"1": cpu},
        "load_average_1min": 1.0,
        "cpus": 2,
        "step_response": {"rise_s": 1.0, "overshoot_pct": 2.0, "settle_s": 2.0},
        "replay_tracking_u": {"max": 0.5, "mean": 0.1, "max_xy": 0.4, "max_z": 0.3},
        "replay": {"steps": 10, "uavs": 5, "dt_s": 0.5, "unit_m": 2.0},
    }
    text = format_bench(res)
    assert "1 " in text and "overshoot 2.0 %" in text
    json.dumps(res)
    res["_traces"] = {
        "step": step_response(2.0),
        "replay_deviation_u": np.abs(np.random.default_rng(0).normal(size=(5, 10))),
    }
    plot_bench(res, tmp_path / "bench.png")
    assert (tmp_path / "bench.png").stat().st_size > 10_000
