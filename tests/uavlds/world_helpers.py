"""Scene pieces shared by the world's rule tests (test_world, test_world_reference)."""

from __future__ import annotations

import numpy as np

from uavlds.layout import CARGO_SMALL
from uavlds.world import BOX_HELD, World


def place(w: World, positions: dict[int, tuple[float, float, float]]) -> np.ndarray:
    """Current positions with some UAVs moved: (N, 3) to hand to ``step_positions``."""
    pos = w.state.pos[0].copy()
    for i, p in positions.items():
        pos[i] = p
    return pos


def hold(w: World, i: int, cargo: int, box: int, partner: int = -1) -> None:
    """UAV ``i`` of world 0 holds box ``box`` of kind ``cargo`` (with ``partner`` for a big pair)."""
    s = w.state
    s.cargo[0, i], s.held[0, i], s.partner[0, i] = cargo, box, partner
    s.dest[0, i] = (s.small_dest if cargo == CARGO_SMALL else s.big_dest)[0, box]
    (s.small_status if cargo == CARGO_SMALL else s.big_status)[0, box] = BOX_HELD
