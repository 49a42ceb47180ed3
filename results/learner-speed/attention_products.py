"""Forward + backward CPU time of the critic's attention products (5 agents, batch 1024,
4 heads of 32): the einsums of before 2026-12-20 (in fp32 the second one was a broadcast
product summed over j) against ``maac.pair_dots`` and ``maac.attend``, in bf16 autocast and
in fp32.

Usage: python results/learner-speed/attention_products.py THREADS
"""

import math
import sys
import time

import torch

from uavlds.learn.maac import attend, pair_dots

N, B, HEADS, D_K = 5, 1024, 4, 32
MASK = torch.eye(N, dtype=torch.bool)[:, :, None, None]
VARIANTS = {
    "einsum logits + einsum attend (before)": (
        lambda q, k: torch.einsum("ibhd,jbhd->ijbh", q, k),
        lambda w, v: torch.einsum("ijbh,jbhd->ibhd", w, v),
    ),
    "einsum logits + broadcast sum (fp32 before)": (
        lambda q, k: torch.einsum("ibhd,jbhd->ijbh", q, k),
        lambda w, v: (w.unsqueeze(-1) * v.unsqueeze(0)).sum(1),
    ),
    "pair_dots + attend (now)": (pair_dots, attend),
}


def cpu_ms(dtype: torch.dtype, logits_of, attend_of) -> float:
    """Median CPU milliseconds of forward + backward of the attention core over 10 runs."""
    torch.manual_seed(0)
    xs = [torch.randn(N, B, HEADS * D_K).to(dtype).requires_grad_() for _ in range(3)]
    g_out, g_logits = torch.randn(N, B, HEADS * D_K), torch.randn(N, N, B, HEADS)

    def run() -> None:
        q, k, v = (x.view(N, B, HEADS, D_K) for x in xs)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
            logits = logits_of(q, k).float()
            w = torch.softmax((logits / math.sqrt(D_K)).masked_fill(MASK, float("-inf")), dim=1)
            out = attend_of(w.to(v.dtype), v).reshape(N, B, -1)
        ((out.float() * g_out).sum() + (logits.masked_fill(MASK, 0.0) * g_logits).sum()).backward()

    for _ in range(3):
        run()
    times = []
    for _ in range(10):
        t = time.process_time()
        run()
        times.append(time.process_time() - t)
    return sorted(times)[len(times) // 2] * 1e3


if __name__ == "__main__":
    torch.set_num_threads(int(sys.argv[1]))
    torch.set_flush_denormal(True)
    for dtype in (torch.bfloat16, torch.float32):
        for name, (logits_of, attend_of) in list(VARIANTS.items()) * 2:  # twice, alternated
            print(
                f"{str(dtype):15s} {name:40s} {cpu_ms(dtype, logits_of, attend_of):7.2f} CPU-ms", flush=True
            )
