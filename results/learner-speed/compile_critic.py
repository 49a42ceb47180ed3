"""torch.compile (inductor, CPU) on MAAC's attention critic against eager: forward +
backward of one critic step's loss (batch 1024, 5 agents, configs/paper.yaml's sizes, fp32),
CPU and wall milliseconds, medians of 8, alternated twice, and the first call's compile time.
Two compiled forms: the whole critic (its batch norms break the graph: 11 graphs) and the
critic after its input batch norms in one graph (``fullgraph=True``; MAAC's critic, no
IMAHAC switch).

Usage: python results/learner-speed/compile_critic.py THREADS
"""

import sys
import time

import torch
import torch.nn.functional as F

from uavlds.learn.common.nets import fast_kernels_, fp32_linear, leaky_relu
from uavlds.learn.maac import AttentionCritic, MAACConfig, attend, pair_dots

N, B, D, A = 5, 1024, 84, 7


def after_norms(c: AttentionCritic, s_in: torch.Tensor, sa_in: torch.Tensor):
    """AttentionCritic.forward from its batch norms' outputs on (MAAC's critic)."""
    n, b, _ = s_in.shape
    s = leaky_relu(c.s_enc(s_in))
    sa = leaky_relu(c.sa_enc(sa_in))
    keys = c.key(sa).view(n, b, c.heads, c.d_k)
    values = leaky_relu(c.value(sa)).view(n, b, c.heads, c.d_k)
    queries = c.query(s).view(n, b, c.heads, c.d_k)
    logits = pair_dots(queries, keys)
    scaled = (logits / c.d_k**0.5).masked_fill(c.self_mask[:, :, None, None], float("-inf"))
    attended = attend(torch.softmax(scaled, dim=1), values).reshape(n, b, -1)
    hid = leaky_relu(c.fc1(torch.cat([s, attended], dim=-1)))
    return fp32_linear(c.fc2, hid), logits


if __name__ == "__main__":
    torch.set_num_threads(int(sys.argv[1]))
    torch.set_flush_denormal(True)
    torch.manual_seed(0)
    critic = AttentionCritic(N, D, A, MAACConfig(precision="fp32"))
    fast_kernels_(critic)
    obs = torch.randn(B, N, D).transpose(0, 1)  # agent-major view, as the replay hands it
    act = F.one_hot(torch.randint(0, A, (N, B)), A).float()

    def step(forward) -> None:
        q, logits = forward(obs, act)
        (q.square().mean() + 1e-3 * critic.attention_penalty(logits)).backward()

    compiled = torch.compile(critic)
    core = torch.compile(after_norms, fullgraph=True)

    def compiled_core(o: torch.Tensor, a: torch.Tensor):
        return core(critic, critic.s_norm(o), critic.sa_norm(torch.cat([o, a], -1)))

    for name, forward in (("compiled", compiled), ("compiled after the norms", compiled_core)):
        t = time.perf_counter()
        step(forward)
        print(f"first call, {name} (compiles): {time.perf_counter() - t:.1f} s wall", flush=True)
    forms = (("eager", critic), ("compiled", compiled), ("compiled after the norms", compiled_core))
    for name, forward in forms * 2:
        for _ in range(2):
            step(forward)
        times = []
        for _ in range(8):
            c, w = time.process_time(), time.perf_counter()
            step(forward)
            times.append((time.process_time() - c, time.perf_counter() - w))
        cpu, wall = sorted(times)[4]
        print(
            f"{name:24s} forward + backward: {cpu * 1e3:6.1f} CPU-ms, {wall * 1e3:6.1f} ms wall", flush=True
        )
