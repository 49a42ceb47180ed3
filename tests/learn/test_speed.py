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


def test_time_to_score_stops_at_the_first_evaluation_that_reaches_the_goal(tiny_config, tmp_path):
    from uavlds.learn.common.config import load_run_config
    from uavlds.learn.time_to_score import heuristic_score, time_to_score

    run = load_run_config(tiny_config, "maac")
    cpu = torch.device("cpu")
    # Score >= 0 always: a target of 0 is reached at the first evaluation.
    got = time_to_score(run, 0, tmp_path / "a", target=0.0, budget_s=3600, eval_every=200, device=cpu)
    assert got["reached"] and got["env_steps"] == 200 and len(got["evaluations"]) == 1
    assert got["train_minutes"] > 0 and got["train_cpu_minutes"] > 0
    # An unreachable target stops at the budget (0 s: after the first evaluation) unreached.
    got = time_to_score(run, 0, tmp_path / "b", target=1e9, budget_s=0, eval_every=200, device=cpu)
    assert not got["reached"] and got["env_steps"] is None and len(got["evaluations"]) == 1
    assert got["heuristic_score"] == pytest.approx(heuristic_score(run.world, 2, run.train.eval_seed))


def test_time_to_score_resumes_a_stopped_run_as_if_it_had_not_stopped(tiny_config, tmp_path):
    import json
    import os
    import signal

    from uavlds.cli import UserError
    from uavlds.learn.checkpoint import CheckpointError
    from uavlds.learn.common.config import load_run_config
    from uavlds.learn.time_to_score import PROGRESS_NAME, time_to_score

    run = load_run_config(tiny_config, "maac")  # 1200 steps: evaluations at 400, 800, 1200
    cpu = torch.device("cpu")

    def scores(result):
        return [(r["env_steps"], r["score"]) for r in result["evaluations"]]

    def tts(out, budget_s, resume, target=1e9):
        return time_to_score(run, 0, out, target, budget_s, eval_every=400, device=cpu, resume=resume)

    whole = tts(tmp_path / "whole", 3600, resume=False)
    assert [s for s, _ in scores(whole)] == [400, 800, 1200]
    # Ctrl-C after the first evaluation: the trainer stops after one more step, checkpointed.
    interrupted = time_to_score(
        run,
        0,
        tmp_path / "ctrl-c",
        1e9,
        3600,
        400,
        cpu,
        report=lambda row: os.kill(os.getpid(), signal.SIGINT),
        signals=True,
    )
    assert interrupted["stopped"] and interrupted["stopped_at"] == 400 + run.train.n_envs
    assert scores(interrupted) == scores(whole)[:1]
    assert scores(tts(tmp_path / "ctrl-c", 3600, resume=True)) == scores(whole)  # on to 800, as before
    out = tmp_path / "stopped"
    assert [s for s, _ in scores(tts(out, 0, resume=False))] == [400]  # the budget stops it
    with pytest.raises(CheckpointError, match="--resume"):
        tts(out, 3600, resume=False)
    with pytest.raises(UserError, match="another target 1000000000.0"):
        tts(out, 3600, resume=True, target=0.5)
    resumed = tts(out, 3600, resume=True)
    assert scores(resumed) == scores(whole)  # the same training and evaluations
    assert resumed["train_cpu_minutes"] is None and resumed["evaluations"][-1]["train_cpu_minutes"] > 0

    # Stopped after the checkpoint at 1200 steps but before its evaluation was recorded:
    # the resume evaluates that checkpoint first, and finds the same Score.
    record = json.loads((out / PROGRESS_NAME).read_text())
    record["evaluations"] = record["evaluations"][:2]
    (out / PROGRESS_NAME).write_text(json.dumps(record))
    again = tts(out, 3600, resume=True)
    assert scores(again) == scores(whole)
    (out / PROGRESS_NAME).write_text("{not json")
    with pytest.raises(UserError, match="unreadable"):
        tts(out, 3600, resume=True)


def test_time_to_score_cli_prints_the_machine_in_its_json_and_refuses_a_missing_gpu(tiny_config):
    import json
    import subprocess
    import sys

    # As the installed ``uavlds`` runs it (under ``-m uavlds.cli`` the module's UserError is another class).
    main = "import sys; from uavlds.cli import main; sys.exit(main())"
    base = [sys.executable, "-c", main, "bench", "time-to-score", "--algo", "maac", "--config"]
    res = subprocess.run(
        [*base, str(tiny_config), "--eval-every", "200", "--budget-minutes", "0", "--budget-clock", "cpu"]
        + ["--threads", "1", "--json"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["machine"]["cpu"] and out["machine"]["threads"] == 1 and out["machine"]["device"] == "cpu"
    peak = out["machine"]["fp32_matmul_peak_gflops"]
    assert peak["before"] > 0 and peak["after"] > 0 and "fp32 matmul peak" in res.stdout
    assert out["evaluations"][0]["env_steps"] == 200 and len(out["evaluations"]) == 1
    assert out["budget_clock"] == "cpu" and out["budget_minutes"] == 0
    res = subprocess.run([*base, str(tiny_config), "--resume"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "--resume continues the run in --out DIR" in res.stderr
    if torch.cuda.is_available():
        return
    res = subprocess.run(
        [*base, str(tiny_config), "--device", "cuda"], capture_output=True, text=True, timeout=300
    )
    assert (
        res.returncode == 2 and "--device cuda: no CUDA GPU" in res.stderr and "Traceback" not in res.stderr
    )


def test_device_helpers_on_the_cpu():
    from uavlds.learn.common.nets import generator, restore_generator, to_device, to_host

    a, b = np.arange(6, dtype=np.float32).reshape(2, 3), np.arange(4)
    ta, tb = to_device([a, b], torch.device("cpu"))
    assert ta.data_ptr() == a.ctypes.data and tb.dtype == torch.int64  # no copy on the CPU
    assert to_host({"x": torch.tensor(2.5), "y": 1.0}) == {"x": 2.5, "y": 1.0}
    g = generator(torch.device("cpu"), 7)
    state = g.get_state()
    first = torch.rand(3, generator=g)
    restore_generator(g, state)
    torch.testing.assert_close(torch.rand(3, generator=g), first)
    # A state of another device kind (another size): a stream seeded from it, the same every time.
    foreign = torch.arange(16, dtype=torch.uint8)
    restore_generator(g, foreign)
    x = torch.rand(3, generator=g)
    restore_generator(g, foreign)
    torch.testing.assert_close(torch.rand(3, generator=g), x)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_attention_products_have_einsums_values_and_gradients(dtype):
    from uavlds.learn.maac import attend, pair_dots

    n, b, heads, d_k = 5, 64, 4, 8
    gen = torch.Generator().manual_seed(0)
    # q, k, v as the critic makes them: (N, B, heads * d_k) projections viewed per head.
    q, k, v = (torch.randn(n, b, heads * d_k, generator=gen).to(dtype).requires_grad_() for _ in range(3))
    w = torch.softmax(torch.randn(n, n, b, heads, generator=gen), dim=1).to(dtype).requires_grad_()
    g_logits, g_out = torch.randn(n, n, b, heads, generator=gen), torch.randn(n, b, heads, d_k, generator=gen)

    def run(dots, mix):
        for t in (q, k, v, w):
            t.grad = None
        qh, kh, vh = (t.view(n, b, heads, d_k) for t in (q, k, v))
        logits, out = dots(qh, kh), mix(w, vh)
        ((logits.float() * g_logits).sum() + (out.float() * g_out).sum()).backward()
        return [logits, out] + [t.grad.clone() for t in (q, k, v, w)]

    ours = run(pair_dots, attend)
    plain = run(
        lambda a, c: torch.einsum("ibhd,jbhd->ijbh", a, c), lambda a, c: torch.einsum("ijbh,jbhd->ibhd", a, c)
    )
    tol = {"rtol": 1e-5, "atol": 1e-5} if dtype == torch.float32 else {"rtol": 2e-2, "atol": 5e-2}
    for name, mine, theirs in zip(("logits", "out", "dq", "dk", "dv", "dw"), ours, plain):
        assert mine.dtype == theirs.dtype == dtype, name
        torch.testing.assert_close(mine.float(), theirs.float(), **tol, msg=name)


def test_the_matmul_peak_grows_its_product_only_while_one_takes_under_a_tenth_of_a_second(monkeypatch):
    """bf16 without hardware support is emulated (half a minute for one 2048 product on an
    AVX2-only CPU): the size doubles from 256 up to ``n`` only while a product takes under
    0.1 s, and the FLOP rate is the measured size's. A clock that advances ``step`` seconds
    between two readings makes every product take ``step``."""
    import types

    from uavlds.learn import bench

    def clock(step: float) -> types.SimpleNamespace:
        def ticker():
            now = [0.0]

            def tick() -> float:
                now[0] += step
                return now[0]

            return tick

        return types.SimpleNamespace(perf_counter=ticker(), process_time=ticker())

    monkeypatch.setattr(bench, "time", clock(0.05))  # fast: grows to n
    assert bench.matmul_peak_flops(torch.float32, n=1024, reps=2) == pytest.approx((2 * 1024**3 / 0.05,) * 2)
    monkeypatch.setattr(bench, "time", clock(0.2))  # slow: stays at 256
    assert bench.matmul_peak_flops(torch.float32, n=1024, reps=2) == pytest.approx((2 * 256**3 / 0.2,) * 2)


@pytest.mark.parametrize("algo", ["masac", "maddpg", "ddpg", "mappo"])
def test_bench_learn_times_every_off_policy_learner_and_refuses_an_on_policy_one(algo, tmp_path, capsys):
    import json

    import yaml

    from uavlds.cli import main

    from .conftest import TINY

    sizes = {"critic_hidden": 32, "pol_hidden": 32}
    if algo != "mappo":
        sizes.update(batch_size=32, num_updates=2)
    config = tmp_path / "c.yaml"
    config.write_text(yaml.safe_dump({"train": TINY["train"], "world": TINY["world"], "algo": sizes}))
    args = ["--algo", algo, "--config", str(config), "--threads", "1", "--rounds", "2", "--json"]
    code = main(["bench", "learn", *args])
    out, err = capsys.readouterr()
    if algo == "mappo":  # one clear line, no traceback: its update is a rollout's epochs, not a step
        assert code == 2 and "learns from whole rollouts" in err and "Traceback" not in err
        return
    assert code == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert result["algo"] == algo and result["batch_size"] == 32 and result["round_ms"] > 0
    assert result["flops_per_update"] > 0 and result["dissim_active_fraction"] is None
    assert f"{TINY['world']['episode_steps']}-step episode" in out


@pytest.mark.parametrize("algo", ["maac", "imahac", "masac", "ddpg"])
def test_bench_learn_defaults_to_the_paper_world_with_each_learners_own_settings(algo):
    """configs/paper.yaml's algo: section is MAAC's (attention heads, reward scale), which a
    baseline would refuse: without --config a baseline gets that world and its own defaults,
    MAAC's config class (MAAC, IMAHAC) the section."""
    from uavlds.learn.bench import default_run_config

    run = default_run_config(algo)
    assert run.algo == algo and run.world.n_buildings == 3 and run.world.episode_steps == 1000
    assert run.train.steps_per_update == 250 and run.algo_cfg.batch_size == 1024
    if algo in ("maac", "imahac"):
        assert run.algo_cfg.reward_scale == 100.0 and run.algo_cfg.num_updates == 1
    else:
        assert not hasattr(run.algo_cfg, "reward_scale") and run.algo_cfg.num_updates == 4
