"""World config: defaults, YAML round trip, and errors that name the field."""

from pathlib import Path

import pytest

from uavlds.config import ConfigError, WorldConfig, load_config, save_config


def test_yaml_round_trip(tmp_path: Path) -> None:
    cfg = WorldConfig(n_uavs=4, max_small=3)
    save_config(cfg, tmp_path / "w.yaml")
    assert load_config(tmp_path / "w.yaml") == cfg


def test_fields_under_world_key_and_ints_for_floats(tmp_path: Path) -> None:
    (tmp_path / "w.yaml").write_text("world:\n  speed_u_per_s: 2\n  rewards:\n    collision: -5\n")
    cfg = load_config(tmp_path / "w.yaml")
    assert cfg.speed_u_per_s == 2.0 and cfg.rewards.collision == -5.0


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("map_size: -3", "map_size"),
        ("n_buildings: 500", "n_buildings"),
        ("n_uavs: 1", "n_uavs"),
        ("n_uavs: 2.5", "n_uavs"),
        ("speed_u_per_s: fast", "speed_u_per_s"),
        ("dt_s: 0", "dt_s"),
        ("map_size: 12", "map_size"),
        ("spedd_u_per_s: 1.0", "spedd_u_per_s"),
        ("rewards:\n  colision: -10", "rewards.colision"),
        ("rewards:\n  collision: big", "rewards.collision"),
        ("building_height_max_u: 20", "building_height"),
        ("n_uavs: 500", "n_uavs: 500 UAVs"),
        ("rules: uavlds-v1\ndeliver_height_u: 0.2", "deliver_height_u"),
        ("pad_reach_u: 0.01", "pad_reach_u"),
        ("rules: unity", "world.rules"),
    ],
)
def test_bad_values_name_the_field(tmp_path: Path, text: str, field: str) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(text + "\n")
    with pytest.raises(ConfigError, match=field):
        load_config(path)


def test_unreadable_and_invalid_files(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")
    (tmp_path / "x.yaml").write_text("a: [1,\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(tmp_path / "x.yaml")


def test_shipped_example_configs_load() -> None:
    configs = sorted((Path(__file__).parents[2] / "configs").glob("world-*.yaml"))
    assert configs
    for path in configs:
        assert isinstance(load_config(path), WorldConfig)


def test_a_world_config_starts_from_its_base(tmp_path: Path) -> None:
    """``uavlds eval --config`` and the world server read a training config's ``base:`` chain as
    ``uavlds train`` does (they took the default world for one that only named a base)."""
    (tmp_path / "base.yaml").write_text("world: {map_size: 7, n_uavs: 2}\ntrain: {n_envs: 4}\n")
    (tmp_path / "run.yaml").write_text("base: base.yaml\nworld: {n_uavs: 3}\n")
    cfg = load_config(tmp_path / "run.yaml")
    assert (cfg.map_size, cfg.n_uavs) == (7, 3)
    (tmp_path / "loop.yaml").write_text("base: loop.yaml\n")
    with pytest.raises(ConfigError, match="base: the chain comes back"):
        load_config(tmp_path / "loop.yaml")
