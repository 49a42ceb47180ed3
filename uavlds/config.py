"""World configuration: every number of the UAV-LDS world in one frozen dataclass.

Defaults follow docs/environment.md (LogisticsEnv / the paper's Table 2, scaled down to 10/10 boxes).
Lengths are world units (u), times seconds. ``unit_m`` maps 1 u to metres for deployment.

Load and save YAML with :func:`load_config` / :func:`save_config`. Unknown keys and bad values
raise :class:`ConfigError` naming the field as a training config's ``world:`` section holds it
(``world.map_size: must be odd ...``), so a typo never silently falls back to a default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """A configuration file or value is invalid; the message names the field."""


TRAVEL_TARGETS = ("hub", "box")
RULES = ("reference", "uavlds-v1")
"""World rule variants (``WorldConfig.rules``, docs/environment.md "Rules")."""


@dataclass(frozen=True)
class RewardConfig:
    """Reward terms of the reference (smallbox.cs, bigbox.cs, UAVAgent.cs)."""

    small_pickup: float = 20.0
    """Given to a UAV that attaches to a small box."""
    small_deliver: float = 20.0
    """Given to the holder when a small box reaches its pad."""
    big_first_attach: float = 10.0
    """Given to the first UAV that attaches to a waiting big box."""
    big_second_attach_first: float = 10.0
    """Given to the first holder again when a second UAV attaches (the box lifts)."""
    big_second_attach_second: float = 20.0
    """Given to the second UAV when it attaches."""
    big_deliver: float = 30.0
    """Given to each of the pair when a big box reaches its pad."""
    pair_drop: float = -15.0
    """Given to each of the pair when their separation exceeds ``pair_max_sep_u``."""
    single_release: float = -8.0
    """Given to a lone holder that strays more than ``single_release_dist_u`` from its box."""
    travel_scale: float = 0.5
    """Travel reward factor: ``travel_scale * (d_prev - d_curr)`` each step."""
    travel_target: str = "hub"
    """What a UAV that holds nothing is rewarded for approaching: ``hub``, the nearer hub (the
    reference code, docs/environment.md), or ``box``, the nearer waiting box, else the nearer hub when
    none waits (the paper's text: "the nearest package"; boxes hang ``box_spawn_height_u``
    above their hub, so the two differ by that height)."""
    collision: float = -10.0
    """Given on entering contact with a building, a peer, the ground or a wall."""

    def __post_init__(self) -> None:
        if self.travel_target not in TRAVEL_TARGETS:
            raise ConfigError(
                f"world.rewards.travel_target: must be one of {', '.join(TRAVEL_TARGETS)}, got {self.travel_target!r}"
            )


@dataclass(frozen=True)
class WorldConfig:
    """The UAV-LDS world. See docs/environment.md for the reference of each default."""

    rules: str = "reference"
    """Rule variant: ``reference``, the rules of the paper's Unity environment (boxes wait on
    their hub, attach and delivery by contact, contact-begin collisions, the reference's travel
    timing, no early end), or ``uavlds-v1``, the rules the shipped bundles were trained on
    (boxes hang ``box_spawn_height_u`` above their hub, attach and delivery radii, an episode
    ends once every box is delivered). See docs/environment.md for each difference."""
    n_uavs: int = 5
    """Number of UAVs (agents). The observation holds 7 floats per peer."""
    map_size: int = 13
    """Cells per side; cell centres at integers -(map_size//2)..map_size//2. Must be odd."""
    ceiling_u: float = 10.0
    """Height of the map's ceiling (a wall)."""
    n_buildings: int = 3
    """Buildings, one cell each, on random free cells."""
    building_height_min_u: float = 1.0
    """Lowest building top."""
    building_height_max_u: float = 2.0
    """Highest building top."""
    max_small: int = 10
    """Small boxes that appear in an episode (the paper trained with 100)."""
    max_big: int = 10
    """Big boxes that appear in an episode (the paper trained with 100)."""
    box_spawn_height_u: float = 5.0
    """``uavlds-v1``: height above its hub at which a waiting box hangs (under ``reference``
    it rests on the hub)."""
    episode_steps: int = 1000
    """Steps before truncation (``uavlds-v1`` ends an episode early once every box is delivered)."""
    dt_s: float = 0.5
    """Decision period: simulated seconds per env step."""
    speed_u_per_s: float = 1.0
    """Commanded speed of a move action."""
    lag_tau_s: float = 0.5
    """Time constant of the first-order lag from commanded to actual velocity (at ``unit_m`` 2 a
    2 m/s step asks for at most 4 m/s² of a multirotor; see docs/environment.md)."""
    uav_radius_u: float = 0.2
    """Collision radius of a UAV (contact with buildings, ground, walls; twice it between UAVs)."""
    attach_radius_u: float = 0.6
    """``uavlds-v1``: a free UAV attaches to a waiting box within this distance of it."""
    tether_u: float = 0.5
    """``uavlds-v1``: a held box hangs this far below its holder (below the pair's midpoint
    for big boxes)."""
    min_hold_alt_u: float = 1.0
    """A holding UAV cannot descend below this height."""
    deliver_radius_u: float = 0.6
    """``uavlds-v1``: horizontal distance from the pad centre within which a box is on its pad."""
    deliver_height_u: float = 0.6
    """``uavlds-v1``: a box on its pad is delivered once its height is at most this."""
    small_box_size_u: float = 0.5
    """``reference``: edge of a small box's cube (a free UAV attaches by touching it)."""
    big_box_size_u: float = 1.0
    """``reference``: edge of a big box's cube."""
    small_pad_size_u: float = 0.7
    """``reference``: side of a small box's square pad."""
    big_pad_size_u: float = 1.4
    """``reference``: side of a big box's square pad."""
    hang_drop_u: float = 1.2
    """``reference``: a held box's centre hangs at ``max(hang_min_u, z - hang_drop_u)``, z the
    holder's height (the pair's midpoint for a big box)."""
    hang_min_u: float = 0.3
    """``reference``: the lowest a held box's centre hangs."""
    pad_reach_u: float = 0.1
    """``reference``: a held box over its pad touches it (is delivered) once its bottom is at
    most this high (the reference's box keeps gravity between frames and drops onto the pad
    from its lowest hang, bottom 0.05 u for a small box)."""
    pair_max_sep_u: float = 5.0
    """Big-box pair separation above which the box drops back to its hub."""
    single_release_dist_u: float = 5.0
    """A lone big-box holder farther than this from its waiting box lets go."""
    ray_length_u: float = 2.5
    """Length of each ray-cast sensor ray."""
    box_visible_range_u: float = 15.0
    """Waiting boxes farther than this are reported as zeros in the observation."""
    spawn_xy_u: float = 2.0
    """UAVs spawn at x, y ~ U(-spawn_xy_u, spawn_xy_u)."""
    spawn_z_min_u: float = 3.0
    """Lowest spawn height."""
    spawn_z_max_u: float = 6.0
    """Highest spawn height."""
    unit_m: float = 2.0
    """Metres per world unit for deployment (flightlink, sim_bridge)."""
    rewards: RewardConfig = field(default_factory=RewardConfig)
    """Reward terms."""

    def __post_init__(self) -> None:
        self.validate()

    @property
    def half_extent_u(self) -> float:
        """Distance from the map centre to a wall (cells are 1 u)."""
        return self.map_size / 2.0

    def waiting_box_height_u(self, big: bool) -> float:
        """Height above its hub of a waiting box's centre under these rules (the rule kernels
        place it so; for code that draws or fakes a world without them)."""
        if self.rules == "reference":
            return (self.big_box_size_u if big else self.small_box_size_u) / 2
        return self.box_spawn_height_u

    def hang_height_u(self, holder_z: float) -> float:
        """Height of a held box's centre under a holder (a pair's midpoint) at ``holder_z``."""
        if self.rules == "reference":
            return max(self.hang_min_u, holder_z - self.hang_drop_u)
        return holder_z - self.tether_u

    @property
    def n_cells(self) -> int:
        """Cells on the ground."""
        return self.map_size * self.map_size

    def spawn_capacity(self) -> int:
        """UAVs that can spawn clear of each other: a quarter of a 2 r lattice over the spawn box."""
        step = 2.0 * self.uav_radius_u
        across = int(2.0 * self.spawn_xy_u / step) + 1
        up = int((self.spawn_z_max_u - self.spawn_z_min_u) / step) + 1
        return max(2, across * across * up // 4)

    def validate(self) -> None:
        """Raise :class:`ConfigError` naming the first invalid field."""
        positive_ints = ("n_uavs", "map_size", "episode_steps")
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ConfigError(f"world.{name}: must be a positive integer, got {value!r}")
        for name in ("n_buildings", "max_small", "max_big"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise ConfigError(f"world.{name}: must be a non-negative integer, got {value!r}")
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name.endswith(("_u", "_s", "_m")) or f.name == "speed_u_per_s":
                if not isinstance(value, (int, float)) or isinstance(value, bool):
                    raise ConfigError(f"world.{f.name}: must be a number, got {value!r}")
                if not value > 0 and f.name != "building_height_min_u":
                    raise ConfigError(f"world.{f.name}: must be positive, got {value!r}")
        if self.n_uavs < 2:
            raise ConfigError(
                f"world.n_uavs: needs at least 2 UAVs (big boxes need a pair), got {self.n_uavs}"
            )
        if self.map_size % 2 == 0:
            raise ConfigError(
                f"world.map_size: must be odd so that cell centres are integers, got {self.map_size}"
            )
        # Buildings, two hubs and at least one destination cell must fit on the ground.
        if self.n_buildings + 3 > self.n_cells:
            raise ConfigError(
                f"world.n_buildings: {self.n_buildings} buildings leave no free cells for 2 hubs and a pad "
                f"on a {self.map_size}x{self.map_size} map (at most {self.n_cells - 3})"
            )
        if not 0 < self.building_height_min_u <= self.building_height_max_u < self.ceiling_u:
            raise ConfigError(
                "world.building_height_min_u/building_height_max_u: need 0 < min <= max < ceiling_u, got "
                f"{self.building_height_min_u}, {self.building_height_max_u} (ceiling {self.ceiling_u})"
            )
        if not self.spawn_z_min_u <= self.spawn_z_max_u < self.ceiling_u:
            raise ConfigError(
                f"world.spawn_z_min_u/spawn_z_max_u: need min <= max < ceiling_u, got "
                f"{self.spawn_z_min_u}, {self.spawn_z_max_u}"
            )
        if self.spawn_xy_u >= self.half_extent_u:
            raise ConfigError(
                f"world.spawn_xy_u: {self.spawn_xy_u} reaches the walls at {self.half_extent_u}"
            )
        if self.rules not in RULES:
            raise ConfigError(f"world.rules: must be one of {', '.join(RULES)}, got {self.rules!r}")
        if self.rules == "uavlds-v1":
            if self.box_spawn_height_u >= self.ceiling_u:
                raise ConfigError(f"world.box_spawn_height_u: {self.box_spawn_height_u} is above the ceiling")
            if self.min_hold_alt_u - self.tether_u < 0:
                raise ConfigError(
                    "world.min_hold_alt_u: a held box would hang below the ground (min_hold_alt_u < tether_u)"
                )
            if self.deliver_height_u < self.min_hold_alt_u - self.tether_u:
                raise ConfigError(
                    f"world.deliver_height_u: {self.deliver_height_u} is below the lowest a held box can get "
                    f"(min_hold_alt_u - tether_u = {self.min_hold_alt_u - self.tether_u}): "
                    "no box could be delivered"
                )
        else:
            lowest = max(self.hang_min_u, self.min_hold_alt_u - self.hang_drop_u)
            if lowest - self.small_box_size_u / 2 > self.pad_reach_u:
                raise ConfigError(
                    f"world.pad_reach_u: {self.pad_reach_u} is below the lowest a held small box's bottom "
                    f"can get ({lowest - self.small_box_size_u / 2:.3f}): no small box could be delivered"
                )
        fit = self.spawn_capacity()
        if self.n_uavs > fit:
            raise ConfigError(
                f"world.n_uavs: {self.n_uavs} UAVs of radius {self.uav_radius_u} do not fit in the spawn box "
                f"(at most {fit}; widen spawn_xy_u or spawn_z_min_u..spawn_z_max_u)"
            )
        if self.max_small + self.max_big == 0:
            raise ConfigError("world.max_small/max_big: an episode needs at least one box")


def _from_dict(cls: type, data: dict[str, Any], where: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"{where.rstrip('.')}: expected a mapping, got {type(data).__name__}")
    known = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"{where}{unknown[0]}: unknown field (known: {', '.join(sorted(known))})")
    kwargs = {}
    for name, value in data.items():
        if name == "rewards":
            value = _from_dict(RewardConfig, value, f"{where}rewards.")
        elif (
            isinstance(known[name].default, float) and isinstance(value, int) and not isinstance(value, bool)
        ):
            value = float(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:  # pragma: no cover - dataclass signature mismatch
        raise ConfigError(f"{where.rstrip('.')}: {exc}") from None


def config_from_dict(data: dict[str, Any]) -> WorldConfig:
    """Build a validated :class:`WorldConfig` from a plain mapping (e.g. parsed YAML)."""
    cfg = _from_dict(WorldConfig, data, "world.")
    for f in dataclasses.fields(RewardConfig):
        if f.name == "travel_target":
            continue  # a name, checked by RewardConfig itself
        value = getattr(cfg.rewards, f.name)
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise ConfigError(f"world.rewards.{f.name}: must be a number, got {value!r}")
    return cfg


def config_to_dict(cfg: WorldConfig) -> dict[str, Any]:
    """Plain mapping of every field, nested rewards included (YAML- and JSON-safe)."""
    return dataclasses.asdict(cfg)


def _merged(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``: mappings merge key by key (recursively), anything else
    in ``over`` replaces what ``base`` has."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merged(out[key], value)
        else:
            out[key] = value
    return out


def read_config_file(path: str | Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A config file's mapping with its ``base:`` chain applied (``base`` is a path relative
    to the file that names it; the file's own sections go on top)."""
    path = Path(path)
    if path.resolve() in seen:
        raise ConfigError(f"{path}: base: the chain comes back to this file")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read config ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc})") from None
    if not isinstance(data, dict) or "base" not in data:
        return data
    base = data.pop("base")
    if not isinstance(base, str):
        raise ConfigError(f"{path}: base: expected a file name, got {base!r}")
    base_data = read_config_file(path.parent / base, (*seen, path.resolve()))
    if not isinstance(base_data, dict):
        raise ConfigError(f"{path.parent / base}: a base: file must be a mapping of sections")
    return _merged(base_data, data)


def load_config(path: str | Path) -> WorldConfig:
    """Load a YAML world config; the file may hold the fields at top level or under ``world:``,
    and start from another file with ``base:`` (:func:`read_config_file`), as training configs do."""
    path = Path(path)
    data = read_config_file(path)
    if isinstance(data, dict) and "world" in data:
        data = data["world"] or {}
    try:
        return config_from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def save_config(cfg: WorldConfig, path: str | Path) -> None:
    """Write ``cfg`` as YAML (round-trips through :func:`load_config`)."""
    Path(path).write_text(yaml.safe_dump(config_to_dict(cfg), sort_keys=False))
