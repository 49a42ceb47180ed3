"""IMAHAC's pieces: the dissimilarity layer against a hand computation, the fusion actor."""

import numpy as np
import torch

from uavlds.layout import ObservationLayout
from uavlds.learn.actors import FusionActor, MLPActor
from uavlds.learn.imahac import DissimilarityLayer, dissimilarity_weights


def test_dissimilarity_weights_hand_computed():
    # One batch row, 3 agents, 2-d embeddings:
    # SE_0 = (1, 0), SE_1 = (-1, 0) (opposite), SE_2 = (-1, 1) / |.| at 135° from SE_0.
    se = torch.tensor([[[1.0, 0.0]], [[-1.0, 0.0]], [[-1.0, 1.0]]])  # (N=3, B=1, H=2)
    w = dissimilarity_weights(se)[0]
    c = float(1 / np.sqrt(2))  # cos 45°
    expected = torch.tensor(
        [
            [0.0, 1.0, c],  # cos(0,1) = -1 -> 1; cos(0,2) = -c -> c
            [1.0, 0.0, 0.0],  # cos(1,2) = +c -> relu(-c) = 0
            [c, 0.0, 0.0],
        ]
    )
    torch.testing.assert_close(w, expected)


def test_dissimilarity_weights_gradient_matches_the_plain_formula():
    """The Gram matrix's own backward (imahac._Gram) against autograd through the textbook
    formula, and torch's gradcheck in float64."""
    from uavlds.learn.imahac import _Gram

    torch.manual_seed(1)
    se = torch.randn(5, 7, 6, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(_Gram.apply, (se.detach().transpose(0, 1).requires_grad_(),))
    g = torch.randn(7, 5, 5, dtype=torch.float64)

    def plain(x):
        dots = torch.einsum("ibh,jbh->bij", x, x)
        norms = x.norm(dim=-1).transpose(0, 1)
        return torch.relu(-dots / (norms.unsqueeze(2) * norms.unsqueeze(1)))

    got = torch.autograd.grad((dissimilarity_weights(se).double() * g).sum(), se)[0]
    expected = torch.autograd.grad((plain(se) * g).sum(), se)[0]
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-6)


def test_dissimilarity_layer_equals_a_loop_over_agents():
    torch.manual_seed(0)
    n, b, h, out = 4, 6, 8, 5
    layer = DissimilarityLayer(n, h, out)
    se = torch.randn(n, b, h)
    got = layer(se)
    w = dissimilarity_weights(se)
    for i in range(n):
        parts = [w[:, i, j : j + 1] * se[j] for j in range(n) if j != i]
        expected = torch.nn.functional.leaky_relu(layer.fc.agent(i)(torch.cat(parts, dim=-1)), 0.01)
        torch.testing.assert_close(got[i], expected)


def test_fusion_actor_encodes_each_sensor_apart():
    layout = ObservationLayout(5)
    actor = FusionActor(5, layout.size, 7).eval()
    assert [e.weight.shape[1] for e in actor.encoders] == [27, 9, 48]
    x = torch.randn(3, 5, layout.size)
    logits = actor(x)
    assert logits.shape == (3, 5, 7)
    for i in range(5):
        torch.testing.assert_close(actor.agent(i)(x[:, i]), logits[:, i])


def test_actors_agent_i_sees_only_its_own_observation():
    d = ObservationLayout(3).size
    for actor in (MLPActor(3, d, 7).eval(), FusionActor(3, d, 7).eval()):
        x = torch.randn(2, 3, d)
        y = actor(x)
        x2 = x.clone()
        x2[:, 1] += 1.0
        y2 = actor(x2)
        torch.testing.assert_close(y2[:, [0, 2]], y[:, [0, 2]])
        assert not torch.allclose(y2[:, 1], y[:, 1])
