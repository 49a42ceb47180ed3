"""torch.profiler's per-op table of update rounds in fp32 (configs/paper.yaml's sizes unless
CONFIG is given): CPU seconds of 5 rounds, then the tables of 3 profiled rounds by op, by
op and input shapes, and by op and the Python lines that called it (where a copy comes
from). The profiler times ops by wall clock: on a loaded machine read the shares, not the
times.

Usage: python results/learner-speed/profile_round.py {maac,imahac} THREADS [CONFIG]
"""

import dataclasses
import sys
import time

import numpy as np
import torch
from torch.profiler import ProfilerActivity, profile

from uavlds.layout import ObservationLayout
from uavlds.learn.bench import _fill
from uavlds.learn.common.config import load_run_config
from uavlds.learn.common.nets import setup_cpu
from uavlds.learn.registry import build

if __name__ == "__main__":
    algo_name, threads = sys.argv[1], int(sys.argv[2])
    setup_cpu(threads)
    run = load_run_config(sys.argv[3] if len(sys.argv) > 3 else "configs/paper.yaml", algo_name)
    cfg = dataclasses.replace(run.algo_cfg, precision="fp32")
    d = ObservationLayout(run.world.n_uavs).size
    algo = build(run.algo, cfg, run.world.n_uavs, d, 7, seed=0, device=torch.device("cpu"))
    buf = algo.make_buffer(20000, run.world.n_uavs, d)
    _fill(buf, 20000, np.random.default_rng(0))
    for _ in range(3):
        algo.update_step(buf.sample(cfg.batch_size, algo.rng))
    times = []
    for _ in range(5):
        batch = buf.sample(cfg.batch_size, algo.rng)
        t = time.process_time()
        algo.update_step(batch)
        times.append(time.process_time() - t)
    print("cpu ms", [round(x * 1e3, 1) for x in times])
    verbose = torch._C._profiler._ExperimentalConfig(verbose=True)  # keeps the Python stacks
    with profile(
        activities=[ProfilerActivity.CPU], record_shapes=True, with_stack=True, experimental_config=verbose
    ) as p:
        for _ in range(3):
            algo.update_step(buf.sample(cfg.batch_size, algo.rng))
    print(p.key_averages().table(sort_by="self_cpu_time_total", row_limit=40))
    print(p.key_averages(group_by_input_shape=True).table(sort_by="self_cpu_time_total", row_limit=40))
    print(p.key_averages(group_by_stack_n=4).table(sort_by="self_cpu_time_total", row_limit=25))
