"""``uavlds train --resume``: the run's own algo, config, seed and threads; the previous
checkpoint as fallback; CSVs with one line ending."""

import shutil

import pytest
import torch
import yaml

from uavlds.cli import main
from uavlds.learn.checkpoint import load_checkpoint
from uavlds.learn.common.config import load_run_config
from uavlds.learn.common.trainer import Trainer


@pytest.fixture
def restore_threads():
    """The CLI sets torch's process-wide thread count; put it back afterwards."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


def _train(*argv: str) -> int:
    return main(["train", "--steps", "200", "--no-progress", *argv])


def test_resume_uses_the_runs_own_settings_and_refuses_others(tiny_config, tmp_path, capsys, restore_threads):
    """Issue 25 item 5: --resume took another --seed or --threads and rewrote the run's
    record, did not say which config field differed, and demanded --algo and --config."""
    out = tmp_path / "run"
    torch.set_num_threads(2)  # torch's default on a 2-core machine; a new run's default is 1
    assert _train("--algo", "maac", "--config", str(tiny_config), "--seed", "3", "--out", str(out)) == 0
    record = (out / "config.yaml").read_bytes()
    assert yaml.safe_load(record)["seed"] == 3 and yaml.safe_load(record)["threads"] == 1
    capsys.readouterr()

    assert _train("--resume", "--out", str(out), "--seed", "4") == 2
    assert "--seed 4: the run in" in capsys.readouterr().err
    assert _train("--resume", "--out", str(out), "--threads", "2") == 2
    assert "trained with 1 torch threads" in capsys.readouterr().err
    assert _train("--resume", "--out", str(out), "--algo", "imahac") == 2
    assert "--algo imahac" in capsys.readouterr().err
    other = yaml.safe_load(tiny_config.read_text())
    other["algo"]["q_lr"] = 0.002
    other_file = tmp_path / "other.yaml"
    other_file.write_text(yaml.safe_dump(other))
    assert _train("--resume", "--out", str(out), "--config", str(other_file)) == 2
    assert "algo.q_lr: 0.001 in the run, 0.002 now" in capsys.readouterr().err
    assert (out / "config.yaml").read_bytes() == record
    assert load_checkpoint(out)["meta"]["steps"] == 200

    assert main(["train", "--resume", "--out", str(out), "--steps", "400", "--no-progress"]) == 0
    meta = load_checkpoint(out)["meta"]
    assert meta["steps"] == 400 and meta["seed"] == 3 and meta["algo"] == "maac"
    assert (out / "config.yaml").read_bytes() == record
    assert _train("--out", str(tmp_path / "new")) == 2
    assert "--algo and --config: needed to start a run" in capsys.readouterr().err


def test_a_truncated_checkpoint_falls_back_to_the_previous_one_bit_exactly(tiny_config, tmp_path):
    """Issue 25 item 6: a truncated checkpoint.pt left nothing to resume from. The previous
    checkpoint (and the buffer chunks it needs, though the ring has moved past them) is kept;
    resuming from it continues exactly as the uninterrupted run."""
    run = load_run_config(tiny_config, "maac")  # buffer 700 rows, checkpoints every 200 steps
    a = Trainer(run, seed=2, out=tmp_path / "a", progress=False)
    a.train(1000)  # at 1000 the chunk of rows 0-200 is dead for checkpoint.pt, live for prev
    a.close()
    full = {k: v.clone() for k, v in a.algo.state_dict()["actor"].items()}
    csv_full = (tmp_path / "a" / "train.csv").read_bytes()
    assert b"\r" not in csv_full  # one line ending (the header had "\n", the rows "\r\n")
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    ckpt = tmp_path / "b" / "checkpoint.pt"
    ckpt.write_bytes(ckpt.read_bytes()[:4096])  # a full disk, a bad copy
    b = Trainer(run, seed=2, out=tmp_path / "b", resume=True, progress=False)
    assert b.env_step == 800
    b.train(1000)
    b.close()
    for k, v in b.algo.state_dict()["actor"].items():
        assert torch.equal(v, full[k]), k
    assert _rows(tmp_path / "b" / "train.csv") == _rows(tmp_path / "a" / "train.csv")


def _rows(path) -> list[list[str]]:
    """A train.csv's rows without its wall-clock columns (collect_s, update_s, wall_s)."""
    return [line.split(",")[:-3] for line in path.read_text().splitlines()]


def test_tensorboard_keeps_the_losses_of_the_checkpoint_step_on_resume(tiny_config, tmp_path):
    """Issue 25 item 6: each resume lost the losses logged at the checkpoint's step. A run
    killed after logging step 400 but before checkpointing it resumes at 200; its losses then
    equal the uninterrupted run's at every step, 200 included."""
    import numpy as np

    from uavlds.learn.plot import read_losses

    run = load_run_config(tiny_config, "maac")
    a = Trainer(run, seed=2, out=tmp_path / "a", progress=False)
    a.train(400)
    a.close()
    full = read_losses(tmp_path / "a")
    (tmp_path / "a" / "checkpoint.prev.pt").replace(tmp_path / "a" / "checkpoint.pt")  # killed before 400's
    b = Trainer(run, seed=2, out=tmp_path / "a", resume=True, progress=False)
    assert b.env_step == 200
    b.train(400)
    b.close()
    resumed = read_losses(tmp_path / "a")
    assert 200 in full["env_step"]
    for name, values in full.items():
        np.testing.assert_array_equal(resumed[name], values, err_msg=name)
