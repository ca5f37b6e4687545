"""Foothold search (thesis 3.9, eqs. 3.20–3.26): vectorized over all triples vs the loop."""

import dataclasses

import numpy as np
import pytest

from robot_server.gait import GaitParams, TerrainMap
from robot_server.gait.footholds import SearchInput, search_footholds, search_footholds_loop
from robot_server.gait.stability import transfer_points
from robot_server.gait.transfer import ground_flow, kinematic_time, work_volume_bounds
from robot_server.model import SILO6, TRIPODS, candidate_footholds

ROBOT = SILO6()
LO, HI, _, _ = work_volume_bounds(ROBOT)


def make_problem(speed: float, crab: float = 0.0, omega: float = 0.0, n: int = 15,
                 spin: bool = False, fixed: tuple[bool, bool, bool] = (False, False, False),
                 ) -> SearchInput:
    """Tripod 1 just lifted (phase 1 done) from the nominal stance, tripod 2 supporting."""
    p = GaitParams()
    legs = list(TRIPODS[0])
    v = speed * np.array([np.cos(crab), np.sin(crab)])
    feet = ROBOT.nominal_feet()
    p1 = feet[legs].copy()
    p1[:, :2] = ground_flow(p1[:, :2], v, omega, p.t1)  # world-vertical lift: drifts back
    p1[:, 2] = -0.181
    cands = []
    for k, leg in enumerate(legs):
        if fixed[k]:
            cands.append(feet[leg][None])
            continue
        xy = candidate_footholds(ROBOT, leg, crab, n)
        cands.append(np.column_stack([xy, np.full(len(xy), -0.20)]))
    sup = list(TRIPODS[1])
    kin_s = kinematic_time(feet[sup, :2], LO[sup], HI[sup], v, omega, p)
    return SearchInput(candidates=tuple(cands), p1=p1, fixed=np.array(fixed), lo=LO[legs],
                       hi=HI[legs], v=v, omega=omega, support_c=speed * float(kin_s.min()),
                       spin=spin)


def random_terrain(seed: int, density: float) -> TerrainMap:
    rng = np.random.default_rng(seed)
    tm = TerrainMap()
    area = 2.0 * 1.6
    for _ in range(rng.poisson(density * area)):
        tm.add_forbidden(rng.uniform(-1.0, 1.0), rng.uniform(-0.8, 0.8), 0.025, 0.075)
    return tm


CASES = [
    dict(speed=0.025), dict(speed=0.05), dict(speed=0.03, crab=0.35),
    dict(speed=0.02, crab=np.pi), dict(speed=0.03, crab=np.pi / 2),
    dict(speed=0.04, omega=0.04), dict(speed=0.0, omega=0.04, spin=True),
    dict(speed=0.025, fixed=(True, False, False)), dict(speed=0.025, n=8),
]


@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorized_search_equals_the_loop(case: dict, seed: int) -> None:
    params = GaitParams()
    prob = make_problem(**case)
    tm = random_terrain(seed, density=4.0)
    fast = search_footholds(prob, params, tm.forbidden)
    slow = search_footholds_loop(prob, params, tm.forbidden)
    assert fast.level == slow.level and fast.n_valid == slow.n_valid
    assert fast.index is not None
    assert fast.ev == pytest.approx(slow.ev, abs=1e-12)
    if fast.index != slow.index:  # only an exact tie may pick another triple
        assert fast.ev == pytest.approx(slow.ev, abs=1e-14)
    assert fast.margin == pytest.approx(slow.margin, abs=1e-12)
    assert fast.landing == pytest.approx(slow.landing, abs=1e-12)
    assert not tm.forbidden(fast.landing[~prob.fixed]).any()


def test_chosen_triple_meets_the_six_conditions_at_25_mm_s() -> None:
    params = GaitParams()
    prob = make_problem(speed=0.025)
    ch = search_footholds(prob, params, TerrainMap().forbidden)
    assert ch.level == 0 and ch.n_valid > 0
    v = 0.025
    f = np.array([prob.candidates[k][ch.index[k], :2] for k in range(3)])
    r_e = v * params.transfer_time  # 0.025 · 4.2 = 0.105 m
    tp = transfer_points(f[None], np.array([1.0, 0.0]), r_e)
    c_f = v * min(kinematic_time(f[k], prob.lo[k], prob.hi[k], prob.v, 0.0, params)
                  for k in range(3))
    r_t2, r_3 = v * ch.t_t2, v * params.t3
    assert tp.L[0] == pytest.approx(ch.L) and tp.margin[0] == pytest.approx(ch.margin)
    assert tp.L[0] < prob.support_c - r_t2  # eq. 3.21
    assert c_f > tp.L[0] + r_e  # eq. 3.22
    assert tp.L[0] > r_3  # eq. 3.23
    assert tp.margin[0] > params.me_min  # eq. 3.24
    assert v * (params.t1 + ch.t_t2 + params.t3) < r_e  # eq. 3.25
    assert ch.ev == pytest.approx(c_f + params.k_ev * tp.margin[0])  # eq. 3.26
    # F' = F + a·R_T2 (eq. 3.20).
    assert ch.landing == pytest.approx(f + np.array([r_t2, 0.0]))


def test_forbidden_zone_on_the_best_foothold_is_avoided() -> None:
    params = GaitParams()
    prob = make_problem(speed=0.025)
    free = search_footholds(prob, params, TerrainMap().forbidden)
    tm = TerrainMap()
    x, y = free.landing[0]
    tm.add_forbidden(float(x), float(y), 0.025, 0.075)
    again = search_footholds(prob, params, tm.forbidden)
    assert again.index is not None and again.index[0] != free.index[0]
    assert np.hypot(*(again.landing[0] - free.landing[0])) >= 0.075
    assert again.ev < free.ev


def test_higher_k_ev_buys_margin() -> None:
    prob = make_problem(speed=0.025)
    low = search_footholds(prob, GaitParams(k_ev=0.0), TerrainMap().forbidden)
    high = search_footholds(prob, dataclasses.replace(GaitParams(), k_ev=1.0),
                            TerrainMap().forbidden)
    assert high.margin >= low.margin and high.kinematic <= low.kinematic


def test_no_foothold_at_all_is_reported() -> None:
    tm = TerrainMap(require_swept=True)  # nothing swept: every landing point forbidden
    ch = search_footholds(make_problem(speed=0.025), GaitParams(), tm.forbidden)
    assert ch.index is None and ch.level == -1
