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


def _plain_layer(layer, se, cos_of):
    """The layer as eq. 2 writes it: concat_j w_ij SE_j, FC_i, LeakyReLU; (N, B, O)."""
    w = dissimilarity_weights(cos_of)
    n = se.shape[0]
    outs = []
    for i in range(n):
        parts = [w[:, i, j : j + 1] * se[j] for j in range(n) if j != i]
        x = torch.cat(parts, dim=-1)
        outs.append(torch.nn.functional.leaky_relu(x @ layer.fc.weight[i] + layer.fc.bias[i], 0.01))
    return torch.stack(outs)


def test_dissimilarity_layer_equals_a_loop_over_agents():
    torch.manual_seed(0)
    n, b, h, out = 4, 6, 8, 5
    layer = DissimilarityLayer(n, h, out)
    se = torch.randn(n, b, h)
    torch.testing.assert_close(layer(se), _plain_layer(layer, se, se))


def test_dissimilarity_layer_skips_samples_whose_weights_are_all_zero_exactly():
    """Samples with all weights 0 skip the FC: values and gradients (SE, cos_of, FC weight and
    bias) equal eq. 2's, in a batch that mixes both kinds and in one with no active sample."""
    torch.manual_seed(0)
    n, b, h, out = 4, 6, 8, 5
    layer = DissimilarityLayer(n, h, out)
    pre = torch.randn(n, b, h)
    pre[:, ::2] = pre[:, ::2].abs()  # even samples: all embeddings in one orthant, weights 0
    for cos_of in (pre, pre[:, ::2]):
        cos_of = cos_of.clone().requires_grad_()
        se = torch.nn.functional.leaky_relu(cos_of.detach(), 0.01).requires_grad_()
        active = dissimilarity_weights(cos_of).flatten(1).any(1)
        assert 0 < active.sum() < b if cos_of.shape[1] == b else not active.any()
        g = torch.randn(n, cos_of.shape[1], out)
        grads = []
        for forward in (layer, lambda s, cos_of: _plain_layer(layer, s, cos_of)):
            y = forward(se, cos_of=cos_of)
            loss = (y * g).sum()
            # SE and cos_of need not be in the graph when no sample is active (a critic uses SE
            # elsewhere too); FC's weight must be, so that Adam's weight decay acts on it.
            d_in = torch.autograd.grad(loss, (se, cos_of), retain_graph=True, materialize_grads=True)
            grads.append((y, *d_in, *torch.autograd.grad(loss, (layer.fc.weight, layer.fc.bias))))
        for got, expected in zip(*grads):
            torch.testing.assert_close(got, expected)


def test_dissimilarity_layer_weighs_by_the_cosines_of_cos_of():
    """With ``cos_of`` the weights come from it and the weighted vectors from ``se``."""
    torch.manual_seed(0)
    n, b, h, out = 3, 4, 6, 5
    layer = DissimilarityLayer(n, h, out)
    pre = torch.randn(n, b, h)
    se = torch.nn.functional.leaky_relu(pre, 0.01)
    assert (dissimilarity_weights(pre) > 0).any()
    torch.testing.assert_close(layer(se, cos_of=pre), _plain_layer(layer, se, pre))


def test_critic_dissimilarity_from_pre_activation_weights_are_not_all_zero():
    """After the encoder's LeakyReLU the embeddings point the same way (weights ~0); the
    pre-activation reading gives the layer non-zero weights from the first step."""
    from uavlds.learn.maac import AttentionCritic, MAACConfig

    torch.manual_seed(0)
    d = ObservationLayout(5).size
    obs = torch.randn(5, 64, d)
    act = torch.nn.functional.one_hot(torch.randint(0, 7, (5, 64)), 7).float()
    fractions = {}
    for cos_of in ("embedding", "pre_activation"):
        critic = AttentionCritic(5, d, 7, MAACConfig(dissimilarity=True, dissim_cos_of=cos_of))
        seen = {}
        critic.dissim.register_forward_hook(
            lambda m, args, kw, out, seen=seen: seen.update(kw), with_kwargs=True
        )
        critic(obs, act)
        fractions[cos_of] = float((dissimilarity_weights(seen["cos_of"]) > 0).float().mean())
    assert fractions["pre_activation"] > 0.2
    assert fractions["pre_activation"] > 2 * fractions["embedding"]


def test_dissim_shared_grad_decides_whether_the_state_encoders_get_the_1_over_n():
    """With the layer on, the state encoders join MAAC's shared parts (gradients scaled by
    1/N) unless dissim_shared_grad is off; the attention's parts are shared either way."""
    from uavlds.learn.maac import AttentionCritic, MAACConfig

    d = ObservationLayout(5).size
    for flag in (True, False):
        critic = AttentionCritic(5, d, 7, MAACConfig(dissimilarity=True, dissim_shared_grad=flag))
        shared = {id(p) for p in critic.shared}
        assert [id(p) in shared for p in critic.s_enc.parameters()] == [flag, flag]
        assert all(id(p) in shared for p in critic.key.parameters())


def test_fusion_actor_encodes_each_sensor_apart():
    layout = ObservationLayout(5)
    for skip in (False, True):
        actor = FusionActor(5, layout.size, 7, skip=skip).eval()
        assert [e.weight.shape[1] for e in actor.encoders] == [27, 9, 48]
        assert actor.fc1.weight.shape[1] == 3 * 64 + (layout.size if skip else 0)
        x = torch.randn(3, 5, layout.size)
        logits = actor(x)
        assert logits.shape == (3, 5, 7)
        for i in range(5):
            torch.testing.assert_close(actor.agent(i)(x[:, i]), logits[:, i])


def test_fusion_actor_skip_feeds_the_observation_to_fc1():
    """With the skip, FC1's weights on the observation columns reach the logits directly:
    zeroing every sensor encoder leaves logits that still depend on the observation."""
    d = ObservationLayout(2).size
    actor = FusionActor(2, d, 7, skip=True).eval()
    with torch.no_grad():
        for enc in actor.encoders:
            enc.weight.zero_()
            enc.bias.zero_()
    x = torch.randn(4, 2, d)
    assert not torch.allclose(actor(x), actor(x + 1.0))


def test_actors_agent_i_sees_only_its_own_observation():
    d = ObservationLayout(3).size
    for actor in (
        MLPActor(3, d, 7).eval(),
        FusionActor(3, d, 7).eval(),
        FusionActor(3, d, 7, skip=True).eval(),
    ):
        x = torch.randn(2, 3, d)
        y = actor(x)
        x2 = x.clone()
        x2[:, 1] += 1.0
        y2 = actor(x2)
        torch.testing.assert_close(y2[:, [0, 2]], y[:, [0, 2]])
        assert not torch.allclose(y2[:, 1], y[:, 1])


def test_active_samples_finds_every_sample_with_a_non_zero_weight_in_bfloat16():
    """Embeddings in bfloat16 (as under autocast), half of them with a pair close to
    orthogonal on either side: every sample where eq. 2's float32 weights are not all 0 is
    active, and the samples whose embeddings all point the same way are not."""
    torch.manual_seed(0)
    n, b, h = 5, 4096, 128
    layer = DissimilarityLayer(n, h, 8)
    x = torch.randn(n, b, h).abs()
    # odd samples: agent 1 = agent 0 without its part along agent 2, plus a tiny +/- share
    # of it, so cos(SE_1, SE_2) is just above or just below 0
    odd = x[:, 1::2]
    u = odd[2] / odd[2].norm(dim=-1, keepdim=True)
    odd[1] = odd[0] - (odd[0] * u).sum(-1, keepdim=True) * u + torch.randn(b // 2, 1) * 1e-3 * u
    x = x.bfloat16()
    needed = set(dissimilarity_weights(x.float()).flatten(1).any(1).nonzero().squeeze(1).tolist())
    found = set(layer.active_samples(x).tolist())
    assert 0.2 * b < len(needed) < 0.5 * b  # the construction gives both kinds
    assert needed <= found
    assert all(i % 2 == 1 for i in found)
