"""Every learner on a device: networks there, checkpoints that load on the CPU, a resume on the
CPU of a run trained there. Here the device is the CPU; where torch sees a GPU (the GPU
check, results/learner-speed/gpu/check.sh) the same tests run on CUDA as well."""

import copy

import numpy as np
import pytest
import torch

from uavlds.env import VectorEnv
from uavlds.learn.checkpoint import load_policy
from uavlds.learn.common.config import run_config_from_dict
from uavlds.learn.common.trainer import Trainer
from uavlds.learn.registry import ALGORITHMS

from .conftest import TINY

DEVICES = [
    "cpu",
    pytest.param("cuda", marks=pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA GPU")),
]


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("algo", ALGORITHMS)
def test_a_learner_trains_on_the_device_and_its_run_goes_on_on_the_cpu(algo, device, tmp_path):
    # The tiny world and schedule; its algo: section holds MAAC's fields, which go to theirs.
    data = copy.deepcopy(TINY)
    maac_only = {k: data["algo"].pop(k) for k in ("attend_heads", "sensor_hidden", "dissim_dim")}
    off_policy = {"num_updates": data["algo"].pop("num_updates")}
    data.update({a: off_policy for a in ALGORITHMS if a != "mappo"})
    data.update(
        maac={**maac_only, **off_policy}, imahac={**maac_only, **off_policy}, mappo={"rollout_steps": 100}
    )
    run = run_config_from_dict(algo, data)
    out = tmp_path / "run"
    trainer = Trainer(run, 0, out, progress=False, device=device)
    try:
        trainer.train(200)
        assert trainer.losses, "no update round ran"
        params = [
            p for m in vars(trainer.algo).values() if isinstance(m, torch.nn.Module) for p in m.parameters()
        ]
        assert params and {p.device.type for p in params} == {device}
    finally:
        trainer.close()

    policy = load_policy(out, sample_seed=0)  # on the CPU, whatever it trained on
    env = VectorEnv(2, run.world, seed=1)
    actions = policy.act(env.reset())
    assert actions.shape == (2, env.n_agents) and np.all((actions >= 0) & (actions < env.n_actions))

    resumed = Trainer(run, 0, out, resume=True, progress=False, device="cpu")
    try:
        assert resumed.env_step == 200
        resumed.train(300)
        assert resumed.env_step == 300 and all(np.isfinite(v) for v in resumed.losses.values())
    finally:
        resumed.close()
