"""Stacked per-agent layers against torch's own per-agent modules."""

import torch
from torch import nn

from uavlds.learn.common.nets import StackedBatchNorm, StackedLinear, per_agent_clip_grad_norm_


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
