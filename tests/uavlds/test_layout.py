"""The observation layout: sizes, order and a hash that must not drift."""

from uavlds.layout import ACTION_DIRECTIONS, ACTIONS, RAY_DIRECTIONS, ObservationLayout

PINNED_HASH_5 = "d1bb53eaa8dc1e06e46bccd5063272f1d5d8fdc4e63d290c19703c980262705f"
"""Changing this breaks every exported bundle: bump LAYOUT_VERSION and say so."""


def test_84_floats_for_5_uavs_in_the_paper_groups() -> None:
    layout = ObservationLayout(5)
    assert layout.size == 84
    sizes = {k: v.stop - v.start for k, v in layout.sensor_slices.items()}
    assert sizes == {"ray": 27, "ins": 9, "radar": 48}
    assert [n for n, _ in layout.fields] == [
        "ray", "ins_pos", "ins_vel", "ins_cargo", "peers", "hub_pos", "hub_dist", "box_pos", "box_dist", "dest",
    ]  # fmt: skip


def test_hash_is_pinned_and_depends_on_the_fleet_size() -> None:
    assert ObservationLayout(5).hash == PINNED_HASH_5
    assert ObservationLayout(5).to_dict()["hash"] == PINNED_HASH_5
    assert ObservationLayout(4).hash != PINNED_HASH_5


def test_action_table_and_rays() -> None:
    assert [n for n, _ in ACTIONS] == ["stay", "forward", "backward", "left", "right", "up", "down"]
    assert (
        ACTION_DIRECTIONS.shape == (7, 3) and (abs(ACTION_DIRECTIONS).sum(1) == [0, 1, 1, 1, 1, 1, 1]).all()
    )
    assert RAY_DIRECTIONS.shape == (9, 3)
    assert (RAY_DIRECTIONS[8] == [0, 0, -1]).all()
