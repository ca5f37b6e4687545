"""The lift-off planner (thesis 3.7, ``crab.plan_lift``): which tripod lifts, and when — with
the two inputs the free gait adds to the thesis's rule: the tripod whose last transfer found
no foothold (``avoid``) and a body the speed gating holds still (``exhausted``)."""

from __future__ import annotations

import numpy as np

from robot_server.gait import GaitParams
from robot_server.gait.crab import plan_lift
from robot_server.gait.free_gait import work_volume_bounds
from robot_server.model import SILO6, TRIPODS

ROBOT = SILO6()
LO, HI, _, _ = work_volume_bounds(ROBOT)
V = np.array([0.05, 0.0])
"""Straight ahead at the thesis's 0.05 m/s."""


def stance(at: float, other: float = 0.18) -> np.ndarray:
    """The nominal stance with tripod 0's feet ``at`` [m] ahead of their volumes' rear walls
    and tripod 1's ``other`` [m] (0.18: the middle)."""
    feet = ROBOT.nominal_feet()
    for tripod, x in ((0, at), (1, other)):
        for leg in TRIPODS[tripod]:
            feet[leg, 0] = LO[leg, 0] + x
    return feet


def test_the_tripod_with_the_least_travel_lifts_once_it_is_used_up() -> None:
    p = GaitParams()
    dec = plan_lift(stance(0.0), LO, HI, V, 0.0, False, p)
    assert dec.tripod == 0 and dec.condition in (1, 2)
    # With travel left and the CoG short of the other tripod's transfer point: nobody lifts.
    assert plan_lift(stance(0.1, 0.3), LO, HI, V, 0.0, False, p).tripod is None


def test_after_a_failed_transfer_the_other_tripod_lifts_instead() -> None:
    # A middle foot beside a zone on a sideways walk away from it: its tripod found no
    # foothold, went back down, and lifted again and again. The other goes first now, and
    # its stance gives the first room on the next transfer.
    p = GaitParams()
    feet = stance(0.0)
    assert plan_lift(feet, LO, HI, V, 0.0, False, p, avoid=0).tripod == 1
    assert plan_lift(feet, LO, HI, V, 0.0, False, p, avoid=1).tripod == 0
    # Only if the first alone keeps the body stable: with it on two feet, the rule stands.
    narrow = feet.copy()
    narrow[list(TRIPODS[0]), 1] *= 0.05
    dec = plan_lift(narrow, LO, HI, V, 0.0, False, p, avoid=0)
    assert dec.tripod != 1


def test_a_body_the_speed_gating_holds_lifts_a_tripod() -> None:
    # The gating holds the body for a wall the planner's horizontal travel does not see (a
    # foot at its vertical reach); the planner saw travel left and the CoG short of the
    # transfer point, so neither tripod lifted: the robot stood still for good, state
    # ``mission``, nothing stuck (the station's stuck journey, at a lane-end turn).
    p = GaitParams()
    feet = stance(0.1, 0.3)
    assert plan_lift(feet, LO, HI, V, 0.0, False, p).tripod is None
    dec = plan_lift(feet, LO, HI, V, 0.0, False, p, exhausted=True)
    assert dec.tripod == 0 and dec.condition == 2


def test_a_blocked_body_lifts_the_tripod_that_can_when_the_one_due_cannot() -> None:
    # MuJoCo's rough ground (the L field, seed 3): a spin in place with six feet down, the
    # middle-right foot at its volume's front wall (travel used up; its tripod, 0,
    # transferred last). The spin's rule lifts the other tripod (3.10.2), but tripod 0 alone
    # leaves ME = 0.045 m < ME_min; tripod 1 alone keeps 0.133 m. Waiting changed nothing
    # (the body cannot turn): the robot stood "held at the stability floor" for good.
    # Tripod 0 lifts again instead and takes a stance from which the spin goes on.
    p = GaitParams()
    feet = np.array([[0.592, 0.344, -0.32], [0.283, -0.423, -0.328], [-0.043, 0.543, -0.3],
                     [0.18, -0.475, -0.285], [-0.252, 0.418, -0.253], [-0.427, -0.357, -0.3]])
    omega = -0.044
    dec = plan_lift(feet, LO, HI, np.zeros(2), omega, True, p, last=0)
    assert dec.tripod == 0
    # Where the due tripod can lift, it does: the middle-right foot 3 cm back keeps
    # tripod 0 alone at ME 0.058 m, and the spin alternates as the thesis has it.
    roomy = feet.copy()
    roomy[3, 0] = 0.15
    assert plan_lift(roomy, LO, HI, np.zeros(2), omega, True, p, last=0).tripod == 1
