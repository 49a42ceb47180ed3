"""Policy inference benchmark: ONNX Runtime (torch-free process) against torch.

:func:`bench_ort` must run in a process that never imported torch (``python -m
policy_export.bench DIR``, which prints one JSON line), so that the numbers are those of an
onboard process; :func:`bench_torch` then measures the same architecture in torch.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

BATCH = 1024
"""Batch size of the throughput measurement."""


def time_calls(fn: Callable[[], object], iters: int, warmup: int | None = None) -> np.ndarray:
    """Wall time of each of ``iters`` calls of ``fn`` after ``warmup`` untimed ones: (iters,) µs."""
    for _ in range(iters // 10 if warmup is None else warmup):
        fn()
    out = np.empty(iters)
    clock = time.perf_counter_ns
    for k in range(iters):
        t0 = clock()
        fn()
        out[k] = clock() - t0
    return out / 1e3


def sample_obs(n: int, size: int, seed: int = 0) -> np.ndarray:
    """(n, size) float32 in [-6, 6]: the network's cost does not depend on the values."""
    return np.random.default_rng(seed).uniform(-6, 6, size=(n, size)).astype(np.float32)


def bench_ort(bundle_dir: str | Path, iters: int = 20000, variant: str = "fp32") -> dict[str, Any]:
    """Latency of ``load_bundle(dir).agent(0).act`` on 1 and 5 observations, throughput at BATCH,
    and the fleet call ``bundle.act`` on one env's 5 observations (one model per agent); one thread."""
    from policy_export.bundle import load_bundle

    bundle = load_bundle(bundle_dir, threads=1, variant=variant)
    policy, d, n = bundle.agent(0), bundle.layout.size, bundle.n_agents
    one, five, big = sample_obs(1, d), sample_obs(n, d), sample_obs(BATCH, d)
    fleet = five[None]  # (1, N, D): one env
    single = time_calls(lambda: policy.act(one), iters)
    batch5 = time_calls(lambda: policy.act(five), iters // 2)
    fleet_t = time_calls(lambda: bundle.act(fleet), iters // 10)
    batch = time_calls(lambda: policy.act(big), max(20, iters // 200))
    return {
        "latency_us": {"median": float(np.median(single)), "p99": float(np.percentile(single, 99))},
        "batch5_latency_us": float(np.median(batch5)),
        "fleet_act_us": float(np.median(fleet_t)),
        "batch1024_per_s": float(BATCH / (np.median(batch) / 1e6)),
        "torch_loaded": "torch" in sys.modules,
        "variant": variant,
    }


def bench_torch(module: Any, obs_size: int, iters: int = 20000) -> dict[str, Any]:
    """The same measurements for a torch module (B, D) -> (B, 7) in inference mode, one thread."""
    import torch

    torch.set_num_threads(1)
    module = module.eval()
    one, big = (torch.from_numpy(sample_obs(k, obs_size)) for k in (1, BATCH))

    def act(x: torch.Tensor) -> np.ndarray:
        with torch.inference_mode():
            return module(x).argmax(dim=-1).numpy()

    single = time_calls(lambda: act(one), iters)
    batch = time_calls(lambda: act(big), max(20, iters // 200))
    return {
        "torch_latency_us": float(np.median(single)),
        "torch_p99_us": float(np.percentile(single, 99)),
        "torch_batch1024_per_s": float(BATCH / (np.median(batch) / 1e6)),
    }


def main(argv: list[str]) -> int:
    """``python -m policy_export.bench DIR [ITERS [VARIANT]]``: bench_ort as one JSON line."""
    bundle_dir, iters = argv[0], int(argv[1]) if len(argv) > 1 else 20000
    variant = argv[2] if len(argv) > 2 else "fp32"
    print(json.dumps(bench_ort(bundle_dir, iters, variant)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
