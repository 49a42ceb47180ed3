"""Per-agent networks evaluated for all agents at once.

Every agent has its own weights, but the weights are stacked along a leading agent axis and
applied with one batched matmul (``torch.baddbmm``), so N agents cost one kernel call, not N.
Activations are agent-major: ``(N, B, features)``.

Each stacked module can hand out agent ``i``'s slice as a plain torch module (``agent(i)``),
built from standard layers only (Linear, LeakyReLU, arithmetic), for ONNX export.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


class StackedLinear(nn.Module):
    """N independent ``nn.Linear(in_dim, out_dim)`` layers: ``(N, B, in) -> (N, B, out)``.

    Initialised like ``nn.Linear`` (uniform in ±1/sqrt(in_dim) for weight and bias).
    """

    def __init__(self, n: int, in_dim: int, out_dim: int, bias: bool = True) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_dim)
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim).uniform_(-bound, bound)) if bias else None
        self.pad_to = 0
        """Compute with the weights zero-padded to this many output columns (see
        :func:`fast_kernels_`); 0: as stored."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        weight, bias, out_dim = self.weight, self.bias, self.weight.shape[-1]
        if out_dim >= self.pad_to:
            return torch.bmm(x, weight) if bias is None else torch.baddbmm(bias, x, weight)
        pad = (0, self.pad_to - out_dim)
        weight = F.pad(weight, pad)
        y = torch.bmm(x, weight) if bias is None else torch.baddbmm(F.pad(bias, pad), x, weight)
        return y[..., :out_dim]

    def agent(self, i: int) -> nn.Linear:
        """Agent ``i``'s layer as an ``nn.Linear`` (a copy)."""
        n, in_dim, out_dim = self.weight.shape
        lin = nn.Linear(in_dim, out_dim, bias=self.bias is not None)
        with torch.no_grad():
            lin.weight.copy_(self.weight[i].T)
            if self.bias is not None:
                lin.bias.copy_(self.bias[i, 0])
        return lin


class StackedBatchNorm(nn.Module):
    """N independent ``nn.BatchNorm1d(dim, affine=False)``: ``(N, B, dim) -> (N, B, dim)``.

    Same semantics as torch's: in training mode it normalises with the batch's mean and biased
    variance and moves the running estimates (unbiased variance) by ``momentum``; in eval mode
    it uses the running estimates. MAAC normalises every network input this way.
    """

    def __init__(self, n: int, dim: int, momentum: float = 0.1, eps: float = 1e-5) -> None:
        super().__init__()
        self.momentum, self.eps = momentum, eps
        self.register_buffer("running_mean", torch.zeros(n, 1, dim))
        self.register_buffer("running_var", torch.ones(n, 1, dim))
        self.fused = False
        """Training mode through torch's fused kernel (see :func:`fast_kernels_`)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return (x - self.running_mean) * torch.rsqrt(self.running_var + self.eps)
        return self._train(x, 0)

    def cat(self, parts: list[torch.Tensor]) -> torch.Tensor:
        """``self(torch.cat(parts, -1))``, normalised part by part.

        The statistics are per feature, so this is the same normalisation; a part that
        another batch norm has already normalised in a :func:`shared_batch_norm` block (the
        observations, next to the actions in MAAC's state-action input) is then reused.
        """
        width = sum(x.shape[-1] for x in parts)
        if width != self.running_mean.shape[-1]:
            raise ValueError(
                f"parts of {width} features for a batch norm of {self.running_mean.shape[-1]} features"
            )
        if not self.training:
            return self(torch.cat(parts, -1))
        outs, start = [], 0
        for x in parts:
            outs.append(self._train(x, start))
            start += x.shape[-1]
        return torch.cat(outs, -1)

    def _train(self, x: torch.Tensor, start: int) -> torch.Tensor:
        """Training-mode normalisation of features ``start : start + dim`` (x's last axis)."""
        dim = x.shape[-1]
        running_mean = self.running_mean[..., start : start + dim]
        running_var = self.running_var[..., start : start + dim]
        shared = None if x.requires_grad else _shared_norms  # only data is shared
        dev = x.device.type
        key = (x._version, self.eps, torch.is_autocast_enabled(dev), torch.get_autocast_dtype(dev))
        entry = next((e for e in shared or () if e.x is x and e.key == key), None)
        if entry is not None:  # the same batch, normalised before in this block
            if entry.stats is None:
                n, b, d = x.shape
                mean, var = torch.batch_norm_update_stats(
                    x.transpose(0, 1).reshape(b, n * d), None, None, 0.0
                )
                entry.stats = mean.view(n, 1, d), var.view(n, 1, d)
            self._move_running(running_mean, running_var, *entry.stats, x.shape[1])
            return entry.out
        if not self.fused:
            # mean and biased variance over the batch axis; torch.var_mean over a middle
            # axis is ~30x slower on CPU than these two reductions.
            mean = x.mean(1, keepdim=True)
            var = (x - mean).square().mean(1, keepdim=True)
            self._move_running(running_mean, running_var, mean.detach(), var.detach(), x.shape[1])
            out, stats = (x - mean) * torch.rsqrt(var + self.eps), (mean.detach(), var.detach())
        else:
            out, stats = self._fused(x, running_mean, running_var), None
        if shared is not None:
            shared.append(_SharedNorm(x, key, out, stats))
        return out

    def _fused(self, x: torch.Tensor, running_mean: torch.Tensor, running_var: torch.Tensor) -> torch.Tensor:
        # One call of torch's fused kernel over the batch-major (B, N * dim) layout, which
        # is free when x is an agent-major view of batch-major storage (as sampled from the
        # replay); it moves the running estimates in place. 4x faster than the statistics
        # from reductions and elementwise ops over the agent-major tensor.
        n, b, d = x.shape
        flat_mean, flat_var = running_mean.reshape(-1), running_var.reshape(-1)  # copies for a part
        y = F.batch_norm(
            x.transpose(0, 1).reshape(b, n * d),
            flat_mean,
            flat_var,
            training=True,
            momentum=self.momentum,
            eps=self.eps,
        )
        if flat_mean.data_ptr() != running_mean.data_ptr():
            running_mean.copy_(flat_mean.view_as(running_mean))
            running_var.copy_(flat_var.view_as(running_var))
        # Back to agent-major in one copy, already in the autocast dtype that the next
        # layer (always a StackedLinear) would cast it to.
        y = y.view(b, n, d).transpose(0, 1)
        if not torch.is_autocast_enabled(x.device.type):
            return y.contiguous()
        return y.to(torch.get_autocast_dtype(x.device.type), memory_format=torch.contiguous_format)

    def _move_running(
        self,
        running_mean: torch.Tensor,
        running_var: torch.Tensor,
        mean: torch.Tensor,
        var: torch.Tensor,
        b: int,
    ) -> None:
        """Move the running estimates towards a batch's mean and biased variance (N, 1, dim)."""
        with torch.no_grad():
            running_mean.lerp_(mean, self.momentum)
            running_var.lerp_(var * (b / max(b - 1, 1)), self.momentum)

    def agent(self, i: int) -> nn.Module:
        """Agent ``i``'s normalisation with the running estimates (eval semantics)."""
        return Normalize(self.running_mean[i, 0], self.running_var[i, 0], self.eps)


@dataclass
class _SharedNorm:
    """A batch ``x`` normalised in a :func:`shared_batch_norm` block: what else its output
    depends on (x's version, eps, the autocast state), the output, and the batch mean and
    biased variance (N, 1, dim) once a second batch norm needs them."""

    x: torch.Tensor
    key: tuple
    out: torch.Tensor
    stats: tuple[torch.Tensor, torch.Tensor] | None


_shared_norms: list[_SharedNorm] | None = None
"""The entries of the innermost :func:`shared_batch_norm` block; None outside one."""


@contextmanager
def shared_batch_norm() -> Iterator[None]:
    """Normalise each input batch once in the block, however many batch norms see it.

    MAAC gives every network its own BatchNorm on its input, as the reference does, and one
    update step feeds the same observations to five of them (the critic twice, the actor)
    and the next observations to three (the target actor and critic). In training mode their
    outputs are identical: all normalise with the batch's statistics. Inside this block a
    :class:`StackedBatchNorm` in training mode that meets a tensor already normalised in the
    block (the same object, unmodified, same eps and autocast state) returns that output and
    only moves its own running estimates, so they end where they would have (to float
    rounding). Only data is shared: a tensor that requires grad is normalised every time.
    The networks must then only read their batch norms' outputs, never modify them in place.
    1.5–2.5 ms of MAAC's 37 ms update step (2 threads).
    """
    global _shared_norms
    outer, _shared_norms = _shared_norms, []
    try:
        yield
    finally:
        _shared_norms = outer


class Normalize(nn.Module):
    """``(x - mean) / sqrt(var + eps)`` with fixed statistics: the eval form of a batch norm."""

    def __init__(self, mean: torch.Tensor, var: torch.Tensor, eps: float) -> None:
        super().__init__()
        self.register_buffer("mean", mean.detach().clone())
        self.register_buffer("inv_std", torch.rsqrt(var.detach() + eps))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) * self.inv_std


class StackedLayerNorm(nn.Module):
    """N independent ``nn.LayerNorm(dim)`` (with their own gain and bias).

    Float32 out by default. With ``autocast_out`` and inside a CPU autocast region it
    normalises in the autocast dtype (torch's CPU kernel accumulates in float32) and returns
    that dtype: for a LayerNorm whose output only feeds bf16 matmuls, which would round it to
    bf16 anyway. Forward + backward about 30 % faster (5 x 1024 x 128, one thread).
    """

    def __init__(self, n: int, dim: int, eps: float = 1e-5, autocast_out: bool = False) -> None:
        super().__init__()
        self.eps, self.autocast_out = eps, autocast_out
        self.weight = nn.Parameter(torch.ones(n, 1, dim))
        self.bias = nn.Parameter(torch.zeros(n, 1, dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        dev = x.device.type
        if self.autocast_out and torch.is_autocast_enabled(dev):
            dtype = torch.get_autocast_dtype(dev)
            with torch.autocast(dev, enabled=False):
                y = F.layer_norm(x.to(dtype), x.shape[-1:], eps=self.eps)
                return torch.addcmul(self.bias.to(dtype), y, self.weight.to(dtype))
        x = F.layer_norm(x.float(), x.shape[-1:], eps=self.eps)
        return torch.addcmul(self.bias, x, self.weight)


def fast_kernels_(module: nn.Module, cols: int = 16) -> None:
    """Switch the stacked layers of ``module`` to faster kernels for the same formulas.

    Compute-time choices only: parameters, buffers and state_dict keep their names and
    shapes. Measured on one thread here (batch 1024, 5 agents):

    * every :class:`StackedLinear` narrower than ``cols`` outputs (the 7 action outputs) runs
      with zero-padded weights: (5, 1024, 128) x (5, 128, 7) takes 0.96 ms forward and
      3.7 ms forward + backward, padded to 16 columns 0.38 ms and 1.7 ms;
    * every :class:`StackedBatchNorm` in training mode runs torch's fused batch norm over the
      batch-major layout: 0.3 ms against 1.5 ms for (5, 1024, 84).

    The numbers agree up to float rounding (the kernels sum in another order). MAAC and
    IMAHAC use this; the baselines keep the plain kernels, whose exact rounding their seeded
    learning tests were tuned with (a rounding change is enough to flip those).
    """
    for m in module.modules():
        if isinstance(m, StackedLinear):
            m.pad_to = cols
        elif isinstance(m, StackedBatchNorm):
            m.fused = True


def leaky_relu(x: torch.Tensor, inplace: bool = False) -> torch.Tensor:
    """The nonlinearity of every MAAC network (slope 0.01, torch's default).

    ``inplace`` overwrites ``x``: for a layer's output that nothing else reads. The values
    and gradients are the same (the backward reads the sign from the output), and one
    (N, B, hidden) buffer fewer per layer is 0.6 ms of MAAC's update step.
    """
    return F.leaky_relu(x, 0.01, inplace=inplace)


def fp32_linear(layer: StackedLinear, x: torch.Tensor) -> torch.Tensor:
    """Apply ``layer`` in float32 even inside a bfloat16 autocast region.

    Used for output layers (Q values, logits): their FLOPs are negligible, and a bfloat16
    result (8-bit mantissa) would round a Q value of 50 to the nearest 0.25.
    """
    with torch.autocast(x.device.type, enabled=False):
        return layer(x.float())


def per_agent_clip_grad_norm_(params: list[nn.Parameter], max_norm: float) -> torch.Tensor:
    """Clip the gradient norm of each agent's slice of stacked parameters separately.

    Equivalent to calling ``clip_grad_norm_(agent_i_params, max_norm)`` for every agent, as
    MAAC does with one optimizer per policy. Returns the (N,) norms before clipping.
    """
    grads = [p.grad for p in params if p.grad is not None]
    sq = torch.stack([g.flatten(1).pow(2).sum(1) for g in grads]).sum(0)  # (N,)
    norms = sq.sqrt()
    coef = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(coef.view(-1, *([1] * (g.dim() - 1))))
    return norms


def soft_update_(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging of parameters (not buffers, as the reference): t <- (1 - tau) t + tau s."""
    with torch.no_grad():
        t_params = list(target.parameters())
        torch._foreach_lerp_(t_params, list(source.parameters()), tau)


@contextmanager
def eval_mode(module: nn.Module) -> Iterator[None]:
    """``module`` in eval mode for the block (BatchNorm uses, and does not move, its running
    statistics), then back in the mode it came in: for rollouts and evaluations in the
    middle of training."""
    was_training = module.training
    module.eval()
    try:
        yield
    finally:
        module.train(was_training)


@contextmanager
def one_thread() -> Iterator[None]:
    """Run the block on one torch thread.

    For per-step inference on a handful of rows: there a second thread saves nothing, and on
    a loaded machine every parallel region waits for a descheduled thread (measured: a
    (2, 4, 192) x (192, 128) bmm went from 8 µs to 0.4 ms at random).
    """
    prev = torch.get_num_threads()
    if prev == 1:
        yield
        return
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(prev)


def setup_cpu(threads: int | None) -> None:
    """Process-wide settings for training on a CPU, set by everything that trains or times
    training (``uavlds train``, ``compare``'s jobs, ``bench learn``).

    ``threads`` torch threads (None keeps torch's default), freed memory kept
    (:func:`keep_freed_memory`), and denormal floats flushed to zero: after some training a
    network's fp32 activations and gradients hold values below 1e-38, and on CPUs without
    hardware bfloat16 each costs a microcode assist (an IMAHAC update step of
    imahac-tuned.yaml at 50k steps: 178 ms with them, 70 ms flushed, on an Ice Lake core).
    Flushing changes only numbers below 1.2e-38, far under what any loss or weight resolves.
    """
    if threads:
        torch.set_num_threads(threads)
    keep_freed_memory()
    torch.set_flush_denormal(True)


def native_bf16() -> bool:
    """Whether this CPU multiplies bfloat16 in hardware (AVX512-BF16 or AMX tiles), which
    is where bf16 autocast is faster than fp32."""
    cpu = torch.cpu
    return any(
        getattr(cpu, name, lambda: False)()
        for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")
    )


def resolve_device(name: str) -> torch.device:
    """``auto`` (CUDA where torch sees a GPU, else the CPU), ``cpu`` or ``cuda[:i]``.

    Raises :class:`uavlds.cli.UserError` (one line) when CUDA is asked for and absent.
    """
    from uavlds.cli import UserError

    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name.split(":")[0] != "cuda":
        raise UserError(f"--device {name}: must be auto, cpu or cuda[:index]")
    if not torch.cuda.is_available():
        build = "a CPU-only build" if torch.version.cuda is None else f"CUDA {torch.version.cuda}"
        raise UserError(
            f"--device {name}: no CUDA GPU is visible to torch {torch.__version__} ({build}); use --device cpu"
        )
    return torch.device(name)


def generator(device: torch.device, seed: int) -> torch.Generator:
    """A seeded generator on ``device``: the learners draw their actions and noise on the
    device their networks are on (a CPU generator cannot fill a CUDA tensor)."""
    return torch.Generator(device=device).manual_seed(seed)


def restore_generator(gen: torch.Generator, state: torch.Tensor) -> None:
    """``gen.set_state(state)``, or, for a state saved by a generator of another device kind
    (a CPU run resumed on a GPU: the two streams have different states), a stream seeded from
    that state, so the resume is deterministic but not the stream the run would have drawn."""
    try:
        gen.set_state(state)
    except RuntimeError:
        gen.manual_seed(int.from_bytes(bytes(state.flatten()[-8:].tolist()), "little") % (1 << 63))


def to_device(arrays: list[np.ndarray], device: torch.device) -> list[torch.Tensor]:
    """Numpy arrays as tensors on ``device``. On the CPU they share the arrays' memory; on
    another device the float32 ones travel in one host-to-device copy (concatenated, then
    split there) and the others one each (a replay batch: obs, next_obs, rewards, done in the
    first, the int64 actions in the second)."""
    if device.type == "cpu":
        return [torch.from_numpy(a) for a in arrays]
    floats = [a for a in arrays if a.dtype == np.float32]
    packed = torch.from_numpy(np.concatenate([a.ravel() for a in floats])).pin_memory()
    parts = iter(packed.to(device, non_blocking=True).split([a.size for a in floats]))
    return [
        next(parts).view(a.shape)
        if a.dtype == np.float32
        else torch.from_numpy(a).to(device, non_blocking=True)
        for a in arrays
    ]


def to_host(logs: dict[str, torch.Tensor | float]) -> dict[str, float]:
    """A learner's logs as Python floats, with one device-to-host copy for all its tensors."""
    keys = [k for k, v in logs.items() if isinstance(v, torch.Tensor)]
    if not keys:
        return dict(logs)
    values = torch.stack([logs[k].detach().float().reshape(()) for k in keys]).cpu().tolist()
    return {**logs, **dict(zip(keys, values))}


def machine() -> dict:
    """What a speed figure was measured on: CPU model, its vector units as torch uses them,
    torch threads, and the 1-minute load average (on a shared machine it matters)."""
    import os
    import platform

    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() == "model name":
                    model = value.strip()
                elif key.strip() == "flags":
                    flags = set(value.split())
                    break
    except OSError:
        pass
    units = [u for u in ("avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile") if u in flags]
    return {
        "cpu": model,
        "cpus": os.cpu_count(),
        "vector_units": units,
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "native_bf16": native_bf16(),
        "threads": torch.get_num_threads(),
        "load_1min": os.getloadavg()[0],
        "torch": torch.__version__,
    }


def keep_freed_memory() -> bool:
    """Ask glibc to keep freed blocks instead of returning them to the kernel.

    An update round allocates and frees the same multi-MB activation buffers every time;
    glibc's defaults unmap them and the next round page-faults them back in (3-10 ms of
    system time per MAAC round measured here). This is ``MALLOC_MMAP_THRESHOLD_`` and
    ``MALLOC_TRIM_THRESHOLD_`` set from inside the process. Returns False where there is no
    glibc (the call is then a no-op).
    """
    import ctypes
    import ctypes.util

    name = ctypes.util.find_library("c")
    if not name:
        return False
    try:
        libc = ctypes.CDLL(name)
        m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's malloc.h
        return bool(libc.mallopt(m_mmap_threshold, 1 << 30) and libc.mallopt(m_trim_threshold, 1 << 30))
    except (OSError, AttributeError):
        return False
