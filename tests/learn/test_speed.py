"""The fast update round against the straightforward one, the bench and the device switch."""

import copy

import numpy as np
import pytest
import torch

from uavlds.cli import UserError
from uavlds.layout import ObservationLayout
from uavlds.learn.bench import _fill
from uavlds.learn.common.nets import machine, resolve_device
from uavlds.learn.maac import MAAC, MAACConfig
from uavlds.learn.reference_maac import ReferenceMAAC

N = 5
D = ObservationLayout(N).size


def _as_reference(algo: MAAC, of: str) -> ReferenceMAAC:
    """``algo``'s parameters (of="data") or gradients (of="grad") laid out as the reference's."""
    twin = copy.deepcopy(algo)
    if of == "grad":
        for net, source in ((twin.actor, algo.actor), (twin.critic, algo.critic)):
            for p, s in zip(net.parameters(), source.parameters()):
                p.data = s.grad.clone()
    return ReferenceMAAC.from_stacked(twin)


def _pairs(ours: ReferenceMAAC, ref: ReferenceMAAC, grads: bool):
    nets = [(a, b) for a, b in zip(ours.policies, ref.policies)] + [(ours.critic, ref.critic)]
    if not grads:
        nets += [(a, b) for a, b in zip(ours.target_policies, ref.target_policies)]
        nets.append((ours.target_critic, ref.target_critic))
    for a, b in nets:
        for (name, p), q in zip(a.named_parameters(), b.parameters()):
            yield name, p.detach(), (q.grad if grads else q.detach())


def test_update_step_matches_the_straightforward_formulation_at_fp32():
    cfg = MAACConfig(batch_size=128, critic_hidden=64, pol_hidden=64, attend_heads=4, precision="fp32")
    algo = MAAC(cfg, N, D, 7, seed=3)
    buf = algo.make_buffer(2000, N, D)
    _fill(buf, 2000, np.random.default_rng(0))
    with torch.no_grad():  # a critic whose attention is not uniform, so the weights matter
        for p in (algo.critic.key.weight, algo.critic.query.weight):
            p.mul_(8.0)
    algo.target_critic.load_state_dict(algo.critic.state_dict())
    ref = ReferenceMAAC.from_stacked(algo)
    gen = torch.Generator().set_state(algo.gen.get_state())
    for _ in range(2):  # the second step starts from Adam states with history
        batch = buf.sample(cfg.batch_size, algo.rng)
        logs, _ = algo.update_step(batch)
        ref_logs = ref.update_step(batch, gen)
        assert logs["q_loss"] == pytest.approx(ref_logs["q_loss"], rel=1e-5)
        for name, mine, theirs in _pairs(_as_reference(algo, "grad"), ref, grads=True):
            torch.testing.assert_close(mine, theirs, rtol=1e-4, atol=1e-6, msg=f"gradient of {name}")
    for name, mine, theirs in _pairs(_as_reference(algo, "data"), ref, grads=False):
        torch.testing.assert_close(mine, theirs, rtol=1e-4, atol=1e-5, msg=f"weight {name}")


def test_missing_cuda_is_one_clear_line():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA")
    with pytest.raises(UserError, match=r"--device cuda: no CUDA GPU .*use --device cpu") as e:
        resolve_device("cuda")
    assert "\n" not in str(e.value)
    with pytest.raises(UserError, match="must be auto, cpu or cuda"):
        resolve_device("tpu")


def test_machine_names_the_cpu_and_its_vector_units():
    m = machine()
    assert m["cpu"] and m["threads"] == torch.get_num_threads()
    assert m["torch_cpu_capability"] in ("DEFAULT", "NO AVX", "AVX2", "AVX512", "ZVECTOR", "VSX")
    assert set(m["vector_units"]) <= {"avx2", "fma", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile"}
