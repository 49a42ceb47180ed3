"""``uavlds config show``: every default with its doc line, as YAML that loads back to the defaults."""

from __future__ import annotations

import argparse
import dataclasses
import subprocess
import sys

import pytest
import yaml

from uavlds.config import WorldConfig, config_from_dict
from uavlds.config_cli import show


def shown(capsys: pytest.CaptureFixture[str], world: bool = False, algo: str | None = None) -> str:
    assert show(argparse.Namespace(world=world, algo=algo)) == 0
    return capsys.readouterr().out


def test_the_world_section_is_every_default_with_its_doc_line(capsys: pytest.CaptureFixture[str]) -> None:
    text = shown(capsys, world=True)
    assert config_from_dict(yaml.safe_load(text)["world"]) == WorldConfig()
    fields = [f.name for f in dataclasses.fields(WorldConfig)]
    lines = {line.split(":")[0].strip(): line for line in text.splitlines()}
    undocumented = [name for name in fields if "  # " not in lines[name]]
    assert not undocumented, undocumented
    assert "# Number of UAVs (agents)." in lines["n_uavs"]


def test_default_shows_world_and_train_and_algo_shows_its_preset(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("torch", reason="an algorithm's preset is read from its module (uavlds[learn])")
    from uavlds.learn.common.config import TrainConfig
    from uavlds.learn.registry import algo_config

    both = yaml.safe_load(shown(capsys))
    assert set(both) == {"world", "train"}
    assert both["train"] == dataclasses.asdict(TrainConfig())
    algo = yaml.safe_load(shown(capsys, algo="imahac"))["algo"]
    assert algo == dataclasses.asdict(algo_config("imahac"))


def test_a_command_whose_extra_is_not_installed_says_which_to_install() -> None:
    """On a torch-free install (``uavlds[flight,sim]``, or Python 3.12/3.13) ``config show --algo``
    and ``train`` need torch: one line naming the extra, exit 2, no traceback. Here torch is
    hidden from the child process as if not installed."""
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "from uavlds.cli import main\n"
        "sys.exit(main(['config', 'show', '--algo', 'maac']))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip().splitlines() == [
        "uavlds: error: config needs torch, which is not installed: "
        "pip install 'uavlds[learn]' (torch 2.13.0 is pinned, for Python 3.11)"
    ]
