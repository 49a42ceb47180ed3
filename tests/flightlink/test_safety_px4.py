"""The safety layer with PX4's measured response (flightlink.config.AUTOPILOT_BRAKING["px4"]).

PX4 1.15.2 SIH in offboard velocity control (reports/fidelity/px4_stops.py on px4-paper-maac):
the velocity follows a new command after a short delay with a first-order lag, and the position
moves by up to a few tenths of a unit per second beyond the velocity PX4 reports (its velocity
controller holds the estimate, so that motion is not braked). :class:`PX4Response` flies both.
"""

from __future__ import annotations

import numpy as np
import pytest
from flhelpers import closest_approach

from flightlink.config import AUTOPILOT_BRAKING, SafetyConfig, config_from_dict
from flightlink.safety import Fence, check_move, keepout_reach, stop_point

FENCE = Fence.from_world(half_extent_u=6.5, ceiling_u=10.0, margin_u=0.5)
NO_PEERS = np.zeros((0, 3))
PX4 = config_from_dict({"link": {"autopilot": "px4"}}).safety
BEFORE = SafetyConfig(
    reaction_s=0.25, brake_accel_u_per_s2=2.0, reaction_z_s=0.25, brake_accel_z_u_per_s2=2.0
)
"""The model PX4 had before it was measured (the emulation's)."""
ROOF = np.array([3.5, -4.5, 0.0, 4.5, -3.5, 1.370318594001426])
"""px4-paper-maac episode 2's building at (4, -4), u, as the world server sent it."""


class PX4Response:
    """PX4's offboard velocity response, per axis: the velocity follows the command ``DELAY_S``
    late with a first-order lag ``TAU_S`` (a stop goes on for ``v (DELAY_S + TAU_S)``: 0.31 and
    0.44 u from 0.41 and 0.59 u/s level, between the measured median stops, 0.23 and 0.33 u, and
    90th percentiles, 0.32 and 0.46 u); the position moves at ``drift`` (3,) u/s besides, which
    the reported velocity does not show."""

    DELAY_S, TAU_S = np.array([0.2, 0.2, 0.1]), np.array([0.55, 0.55, 0.22])
    DT = 0.01

    def __init__(self, pos, vel, drift=(0.0, 0.0, 0.0)) -> None:
        self.pos, self.vel, self.drift = np.array(pos, float), np.array(vel, float), np.array(drift, float)
        self.queue = [(np.inf, self.vel.copy())]  # (time it takes effect per axis, command)
        self.t, self.target = 0.0, self.vel.copy()

    def step(self, cmd: np.ndarray) -> None:
        self.queue.append((self.t, np.array(cmd, float)))
        for axis in range(3):
            due = [c[axis] for t, c in self.queue if t + self.DELAY_S[axis] <= self.t]
            if due:
                self.target[axis] = due[-1]
        self.vel += (self.target - self.vel) * self.DT / self.TAU_S
        self.pos += (self.vel + self.drift) * self.DT
        self.t += self.DT


def test_px4_gets_its_measured_response_model() -> None:
    assert PX4.reaction_s == 0.6 and PX4.brake_accel_u_per_s2 == 0.9
    assert (PX4.reaction_z_s, PX4.brake_accel_z_u_per_s2, PX4.position_wander_u_per_s) == (0.35, 2.0, 0.15)
    assert SafetyConfig().position_wander_u_per_s == 0.0  # ArduCopter's model is unchanged
    assert set(AUTOPILOT_BRAKING) == {"px4"}


def test_the_px4_response_reproduces_the_measured_stops_and_the_model_is_not_shorter() -> None:
    for v, measured in ((0.41, (0.23, 0.32)), (0.59, (0.33, 0.46))):
        px4 = PX4Response((0, 0, 4), (v, 0, 0))
        for _ in range(600):
            px4.step(np.zeros(3))
        assert measured[0] < px4.pos[0] < measured[1]
    for v in np.linspace(0.4, 1.5, 12):  # the stops measured up to 0.8 u/s; the model beyond them
        px4 = PX4Response((0, 0, 4), (v, 0, 0))
        for _ in range(600):
            px4.step(np.zeros(3))
        level = np.array([v, 0.0, 0.0])
        assert stop_point(np.zeros(3), level, level, 0.0, PX4)[0] >= px4.pos[0]
    for v in (0.42, 0.64, 0.83):  # measured vertically: 0.14, 0.20, 0.27 u (90th percentiles)
        down = np.array([0.0, 0.0, -v])
        assert stop_point(np.zeros(3), down, down, 0.0, PX4)[2] <= -max(0.33 * v, 0.14)


def test_a_px4_hovering_beside_a_wall_is_not_carried_into_it_by_its_position_wander() -> None:
    """px4-paper-maac episode 2, vehicle 0: hovering low (0.49 u) 0.39 u south of a building,
    told nothing but hover (its down moves limited to 0 by the geofence), its position moved
    north at 0.2 u/s while PX4 reported it at rest; the keep-out rule backed it out only once
    inside the 0.25 u margin, at 0.16 then 0.31 u/s, which the drift ate: contact (0.09 u).
    The margin grown by the wander over the reaction time and one period (0.415 u), and the
    wander added to the speed away, keep it clear, even of a drift at the 90th percentile."""
    start = (4.32, -4.89, 0.6)
    assert (
        closest_approach(PX4Response(start, (0, 0, 0), (0.0, 0.2, 0.0)), ROOF, (0, 0, 0), BEFORE) < 0.2
    )  # the contact
    assert closest_approach(PX4Response(start, (0, 0, 0), (0.0, 0.2, 0.0)), ROOF, (0, 0, 0), PX4) > 0.25
    assert closest_approach(PX4Response(start, (0, 0, 0), (0.0, 0.25, 0.0)), ROOF, (0, 0, 0), PX4) > 0.2


def test_the_logged_px4_decision_before_the_contact_now_backs_away() -> None:
    """The same vehicle's decision at vehicle time 1205.04 s, as logged: 0.28 u from the south
    face, at rest by PX4's velocity, policy move down (action 6); the contact came 1.2 s later."""
    pos = np.array([4.324924945831299, -4.783558368682861, 0.5041590929031372])
    own = np.array([-0.01448098011314869, -0.01471862755715847, -0.013484813272953033])
    prev = np.array([0.0, 0.0, 0.021699773147702217])
    args = (pos, np.array([0.0, 0.0, -1.0]), prev, 0.496, 0.5, FENCE, ROOF[None], NO_PEERS)
    before = check_move(*args, BEFORE, own_vel=own)
    assert "keepout" not in before.interventions and before.vel[1] == 0.0  # what it commanded then
    now = check_move(*args, PX4, own_vel=own)
    assert "keepout" in now.interventions and now.vel[1] < -0.2  # away from the wall at y = -4.5


def test_the_logged_px4_descent_beside_a_wall_now_backs_away() -> None:
    """px4-paper-maac episode 3, vehicle 3, at vehicle time 2077.50 s, as logged: descending at
    0.72 u/s 0.35 u west of a building's face (roof 1.34 u), its position moving east at 0.23 u/s
    while PX4 reported 0.00; policy move hover (action 0). Then it was left alone and touched the
    face 0.8 s later (0.16 u); now it is backed away west."""
    building = np.array([1.5, -6.5, 0.0, 2.5, -5.5, 1.3410725213183181])
    pos = np.array([1.1516566276550293, -5.734145641326904, 1.1678133010864258])
    own = np.array([0.0033535619731992483, -0.03242132067680359, -0.7157430052757263])
    args = (pos, np.zeros(3), np.array([0.0, 0.0, -1.0]), 0.448, 0.5, FENCE, building[None], NO_PEERS)
    assert check_move(*args, BEFORE, own_vel=own).vel[0] == 0.0
    now = check_move(*args, PX4, own_vel=own)
    assert "keepout" in now.interventions and now.vel[0] < -0.2


@pytest.mark.parametrize("height", [2.0, 1.5])
def test_a_px4_still_descends_to_a_pad_next_to_a_building(height) -> None:
    """A pad on the cell next to a building: its centre 0.5 u from the wall. The ferry's final
    descent 0.15 u off the centre towards the building (0.35 u from the wall), beside the roof, goes on down, moved
    towards the centre, which lies outside the margin grown by PX4's wander (0.415 u)."""
    building = np.array([-0.5, -0.5, 0.0, 0.5, 0.5, 2.0])
    down = np.array([0.0, 0.0, -1.0])
    for x in (0.85, 1.0):
        out = check_move(
            np.array([x, 0.0, height]), down, down, 0.5, 0.5, FENCE, building[None], NO_PEERS, PX4,
            own_vel=np.zeros(3),
        )  # fmt: skip
        assert out.vel[2] == pytest.approx(-1.0) and out.vel[0] >= 0.0
        assert out.interventions == (() if x == 1.0 else ("keepout",))


def test_a_px4_descending_past_a_roof_corner_is_not_carried_into_it() -> None:
    """px4-paper-maac-braking (the measured braking model flown) episode 2, vehicle 0, the same
    building: at vehicle time 1515.54 s, 0.46 u from the roof's north-east corner and 0.27 u
    above it, the policy asked down (action 6). The path kept the 0.25 u margin, so the move
    went through; the position then moved west at 0.16 u/s while PX4 reported 0.01, and the
    vehicle touched the corner 0.8 s later (0.19 u, logged). The path must now keep the margin
    grown by the wander (:func:`keepout_reach`, 0.415 u), as the back-out does."""
    pos = np.array([4.79321813583374, -3.27878999710083, 1.6399173736572266])
    own = np.array([-0.005006877705454826, -0.2597492039203644, -0.030963581055402756])
    args = (
        pos,
        np.array([0.0, 0.0, -1.0]),
        np.array([0.0, -0.984000027179718, 0.0]),
        0.504,
        0.5,
        FENCE,
        ROOF[None],
    )
    out = check_move(*args, NO_PEERS, PX4, own_vel=own)
    assert "keepout" in out.interventions and out.vel[2] > -0.5  # no longer the descent past the corner
    assert keepout_reach(PX4, 0.5) == pytest.approx(0.415) and keepout_reach(SafetyConfig(), 0.5) == 0.25
    for drift in (0.16, 0.25):  # the measured wander there, and its 90th percentile in the tlogs
        px4 = PX4Response(pos, own, (-drift, 0.0, 0.0))
        assert closest_approach(px4, ROOF, (0, 0, -1), PX4) > 0.25
