"""Stacked per-agent layers against torch's own per-agent modules."""

import pytest
import torch
from torch import nn

from uavlds.learn.common.nets import (
    StackedBatchNorm,
    StackedLayerNorm,
    StackedLinear,
    fast_kernels_,
    per_agent_clip_grad_norm_,
    shared_batch_norm,
)


def test_stacked_linear_equals_one_linear_per_agent():
    torch.manual_seed(0)
    layer = StackedLinear(3, 5, 4)
    x = torch.randn(3, 8, 5)
    y = layer(x)
    for i in range(3):
        torch.testing.assert_close(y[i], layer.agent(i)(x[i]))


def test_stacked_batchnorm_matches_batchnorm1d_in_train_and_eval():
    torch.manual_seed(0)
    bn = StackedBatchNorm(2, 6)
    refs = [nn.BatchNorm1d(6, affine=False) for _ in range(2)]
    for _ in range(3):
        x = torch.randn(2, 16, 6) * 3 + 1
        y = bn(x)
        for i in range(2):
            torch.testing.assert_close(y[i], refs[i](x[i]))
    bn.eval()
    x = torch.randn(2, 4, 6)
    y = bn(x)
    for i in range(2):
        refs[i].eval()
        torch.testing.assert_close(y[i], refs[i](x[i]))
        torch.testing.assert_close(bn.agent(i)(x[i]), refs[i](x[i]))


def test_per_agent_clip_equals_clip_grad_norm_per_agent():
    torch.manual_seed(0)
    a, b = StackedLinear(3, 4, 5), StackedLinear(3, 5, 2)
    x = torch.randn(3, 7, 4) * 10
    b(a(x)).square().sum().backward()
    expected = []
    for i in range(3):
        grads = [
            a.weight.grad[i].clone(),
            a.bias.grad[i].clone(),
            b.weight.grad[i].clone(),
            b.bias.grad[i].clone(),
        ]
        params = [nn.Parameter(torch.zeros_like(g)) for g in grads]
        for p, g in zip(params, grads):
            p.grad = g
        nn.utils.clip_grad_norm_(params, 0.5)
        expected.append([p.grad for p in params])
    per_agent_clip_grad_norm_([a.weight, a.bias, b.weight, b.bias], 0.5)
    for i in range(3):
        got = [a.weight.grad[i], a.bias.grad[i], b.weight.grad[i], b.bias.grad[i]]
        for g, e in zip(got, expected[i]):
            torch.testing.assert_close(g, e)


def test_padded_narrow_layer_equals_the_plain_one_forward_and_backward():
    torch.manual_seed(0)
    plain = StackedLinear(3, 16, 7)
    padded = StackedLinear(3, 16, 7)
    padded.load_state_dict(plain.state_dict())
    fast_kernels_(padded)
    assert padded.pad_to == 16 and padded.weight.shape == (3, 16, 7)  # shapes as stored
    x = torch.randn(3, 32, 16)
    g = torch.randn(3, 32, 7)
    for layer in (plain, padded):
        layer(x).backward(g)
    torch.testing.assert_close(padded(x), plain(x))
    torch.testing.assert_close(padded.weight.grad, plain.weight.grad)
    torch.testing.assert_close(padded.bias.grad, plain.bias.grad)


@pytest.mark.parametrize("batch_major", [True, False])
def test_fused_batchnorm_equals_the_plain_one(batch_major):
    plain, fused = StackedBatchNorm(3, 6), StackedBatchNorm(3, 6)
    fast_kernels_(fused)
    torch.manual_seed(0)
    for _ in range(3):
        # the replay's layout (an agent-major view of batch-major storage) or a contiguous one
        x = (torch.randn(16, 3, 6) * 3 + 1).transpose(0, 1) if batch_major else torch.randn(3, 16, 6) * 3 + 1
        x.requires_grad_()
        y_plain, y_fused = plain(x), fused(x)
        torch.testing.assert_close(y_fused, y_plain)
        assert y_fused.is_contiguous()
        (g_plain,) = torch.autograd.grad(y_plain.square().sum(), x)
        (g_fused,) = torch.autograd.grad(y_fused.square().sum(), x)
        torch.testing.assert_close(g_fused, g_plain, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(fused.running_mean, plain.running_mean)
    torch.testing.assert_close(fused.running_var, plain.running_var)
    with torch.autocast("cpu", dtype=torch.bfloat16):  # hands the next layer its dtype
        assert fused(x).dtype == torch.bfloat16


@pytest.mark.parametrize("fused", [False, True])
def test_cat_of_parts_is_the_batchnorm_of_their_concatenation(fused):
    whole, parts = StackedBatchNorm(3, 7), StackedBatchNorm(3, 7)
    if fused:
        fast_kernels_(whole)
        fast_kernels_(parts)
    torch.manual_seed(0)
    for _ in range(3):
        a, b = (torch.randn(16, 3, 5) * 3 + 1).transpose(0, 1), torch.randn(3, 16, 2) * 2 - 1
        torch.testing.assert_close(parts.cat([a, b]), whole(torch.cat([a, b], -1)))
    torch.testing.assert_close(parts.running_mean, whole.running_mean)
    torch.testing.assert_close(parts.running_var, whole.running_var)
    parts.eval(), whole.eval()
    torch.testing.assert_close(parts.cat([a, b]), whole(torch.cat([a, b], -1)))


@pytest.mark.parametrize("fused", [False, True])
def test_shared_batch_norm_normalises_a_batch_once_and_moves_every_running_estimate(fused):
    torch.manual_seed(0)
    # as in MAAC's critic and actor: one norm sees x twice, one sees it next to the actions
    norms = [StackedBatchNorm(3, 6), StackedBatchNorm(3, 8), StackedBatchNorm(3, 6)]
    alone = [StackedBatchNorm(3, 6), StackedBatchNorm(3, 8), StackedBatchNorm(3, 6)]
    for m in norms + alone:
        if fused:
            fast_kernels_(m)

    def use(m, x, act):
        return [m[0](x), m[1].cat([x, act])[..., :6], m[2](x), m[0](x)]

    for _ in range(2):
        x, act = torch.randn(3, 16, 6) * 3 + 1, torch.randn(3, 16, 2)
        expected = use(alone, x, act)
        with shared_batch_norm():
            got = use(norms, x, act)
            assert got[2] is got[0] and got[3] is got[0]  # computed once
        for g, e in zip(got, expected):
            torch.testing.assert_close(g, e)
    for m, ref in zip(norms, alone):
        torch.testing.assert_close(m.running_mean, ref.running_mean)
        torch.testing.assert_close(m.running_var, ref.running_var)
    with shared_batch_norm():
        y = norms[0](x)
        x.mul_(2)  # changed in place: not the batch normalised above
        torch.testing.assert_close(norms[2](x), alone[2](x))
        assert norms[2](x) is not y
    assert norms[0](x) is not norms[2](x)  # outside the block nothing is shared
    with pytest.raises(ValueError, match="8 features"):
        norms[1].cat([x, x])


def test_shared_batch_norm_does_not_share_inputs_that_require_grad():
    torch.manual_seed(0)
    a, b = StackedBatchNorm(2, 4), StackedBatchNorm(2, 4)
    x = (torch.randn(2, 8, 4) * 3).requires_grad_()
    w = torch.randn(2, 8, 4)
    with shared_batch_norm():
        ya, yb = a(x), b(x)
    assert ya is not yb
    (grad,) = torch.autograd.grad((ya * w).sum() + (yb * w).sum(), x)
    (one,) = torch.autograd.grad((StackedBatchNorm(2, 4)(x) * w).sum(), x)
    torch.testing.assert_close(grad, 2 * one)


def test_layernorm_matches_layernorm_per_agent_and_its_bf16_output_rounds_only():
    torch.manual_seed(0)
    full, low = StackedLayerNorm(3, 8), StackedLayerNorm(3, 8, autocast_out=True)
    with torch.no_grad():
        full.weight.uniform_(0.5, 1.5)
        full.bias.uniform_(-0.5, 0.5)
    low.load_state_dict(full.state_dict())
    x = torch.randn(3, 16, 8) * 3 + 1
    for i in range(3):
        ref = nn.LayerNorm(8)
        with torch.no_grad():
            ref.weight.copy_(full.weight[i, 0])
            ref.bias.copy_(full.bias[i, 0])
        torch.testing.assert_close(full(x)[i], ref(x[i]))
    torch.testing.assert_close(low(x), full(x))  # outside autocast: the same float32 path
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y_full, y_low = full(x), low(x)
    assert y_full.dtype == torch.float32 and y_low.dtype == torch.bfloat16
    torch.testing.assert_close(y_low.float(), y_full, rtol=2e-2, atol=2e-2)  # bf16 rounding


def test_keep_freed_memory_reaches_glibc():
    # This machine runs glibc: both mallopt calls must be accepted (mallopt returns 1).
    from uavlds.learn.common.nets import keep_freed_memory

    assert keep_freed_memory() is True


def test_setup_cpu_flushes_denormals_and_sets_the_threads():
    from uavlds.learn.common.nets import setup_cpu

    threads = torch.get_num_threads()
    try:
        torch.set_flush_denormal(False)
        tiny = torch.tensor([1e-39], dtype=torch.float32)  # below float32's smallest normal, 1.2e-38
        assert (tiny * 1.0).item() > 0
        setup_cpu(1)
        assert (tiny * 1.0).item() == 0.0 and torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(threads)
        torch.set_flush_denormal(False)  # the default, which hypothesis needs
