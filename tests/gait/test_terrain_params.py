"""Terrain belief (thesis 3.4, 3.11 forbidden zones, swept ground) and GaitParams."""

import dataclasses

import numpy as np
import pytest

from robot_server.gait import GaitParams, TerrainMap
from robot_server.model import SILO6


def test_params_defaults_are_the_thesis_ones() -> None:
    p = GaitParams().validate()
    # SPEC §2 reference results: ME_min 50 mm, V 100/300/100 mm/s, and the heights
    # H_1 = −130 mm, H_2 = −110 mm, H_3 = −200 mm of the body frame with the standing foot
    # plane at −200 mm: a lift of 200 − 130 = 70 mm, a descent of at most 200 − 110 = 90 mm.
    standing, h1, h2, h3 = -0.200, -0.130, -0.110, -0.200
    assert p.me_min == 0.05
    assert p.lift_height == pytest.approx(h1 - standing)
    assert p.max_descent == pytest.approx(h2 - h3)
    assert (p.lift_speed, p.move_speed, p.descent_speed) == (0.10, 0.30, 0.10)
    assert (p.k_ev, p.n_candidates) == (0.01, 15)
    # Phase 2 ends H_3/2 above the estimated ground, above the uncertainty I_T (3.6.1).
    assert p.max_descent / 2 > p.terrain_uncertainty
    # The typical transfer time must cover the worst transfer 0.7 + t_2 + 0.9 s (eq. 3.25)
    # with a phase-2 move of a whole stroke (2 × wv_half_x) at V_2.
    assert p.t1 == pytest.approx(0.7) and p.t3 == pytest.approx(0.9)
    stroke = 2 * SILO6().wv_half_x
    assert p.transfer_time > p.t1 + stroke / p.move_speed + p.t3


@pytest.mark.parametrize(
    "field, value",
    [("me_min", 0.0), ("lift_speed", -1.0), ("k_ev", float("nan")), ("n_candidates", 0),
     ("terrain_uncertainty", 0.15), ("failed_zone_safety", 0.01)],
)
def test_params_validate_names_the_parameter(field: str, value: float) -> None:
    p = dataclasses.replace(GaitParams(), **{field: value})
    name = "max_descent" if field == "terrain_uncertainty" else field
    with pytest.raises(ValueError, match=name):
        p.validate()


def test_heights_default_flat_and_from_function() -> None:
    assert TerrainMap().height(np.zeros((4, 5, 2))).shape == (4, 5)
    tm = TerrainMap.from_function(lambda xy: 0.1 * xy[..., 0], uncertainty=0.02)
    assert tm.height(np.array([[2.0, 7.0], [-1.0, 0.0]])) == pytest.approx([0.2, -0.1])
    assert tm.uncertainty == 0.02
    with pytest.raises(ValueError, match="uncertainty"):
        TerrainMap(uncertainty=-0.1)


def test_forbidden_disc_may_be_touched_not_entered() -> None:
    tm = TerrainMap()
    tm.add_forbidden(0.0, 2.0, radius=0.025, safety_radius=0.075)
    pts = np.array([
        [0.0, 2.0],  # zone centre
        [0.0749, 2.0],  # inside the safety disc
        [0.075, 2.0],  # on the safety circle: allowed (thesis 3.11)
        [0.0, 2.0 - 0.2],
    ])
    assert tm.forbidden(pts).tolist() == [True, True, False, False]
    grid = np.stack(np.meshgrid(np.linspace(-0.2, 0.2, 41), np.linspace(1.8, 2.2, 41)), -1)
    f = tm.forbidden(grid)
    d2 = grid[..., 0] ** 2 + (grid[..., 1] - 2.0) ** 2
    assert f.shape == (41, 41) and np.array_equal(f, d2 < 0.075**2) and f.sum() > 50
    with pytest.raises(ValueError, match="radius"):
        tm.add_forbidden(0.0, 0.0, radius=0.1, safety_radius=0.05)
    with pytest.raises(ValueError, match="non-finite"):
        tm.add_forbidden(float("nan"), 0.0, 0.1)
    assert len(tm.forbidden_zones) == 1  # bad input lost nothing


def test_swept_raster_is_conservative_and_gates_footholds() -> None:
    tm = TerrainMap(require_swept=True, swept_resolution=0.01)
    p = np.array([[0.0, 0.0], [0.3, 0.0], [0.5, 0.5]])
    assert tm.forbidden(p).all()  # nothing swept yet
    tm.mark_swept_disc(0.0, 0.0, 0.2)
    r = np.linspace(0, 0.25, 251)
    pts = np.column_stack([r, np.zeros_like(r)])
    sw = tm.swept(pts)
    # Every swept point is inside the disc; the inner part (r < 0.2 − cell diagonal) is swept.
    assert np.all(r[sw] <= 0.2) and np.all(sw[r < 0.2 - 0.0142])
    tm.mark_swept_strip((0.0, 1.0), (2.0, 1.0), half_width=0.1)
    assert tm.swept(np.array([[1.0, 1.0], [1.9, 1.05], [1.0, 1.2], [2.05, 1.0]])).tolist() == \
        [True, True, False, False]
    tm.mark_swept_polygon([(-3, -3), (-2, -3), (-2, -2), (-3, -2)])  # grows the raster
    assert tm.swept(np.array([[-2.5, -2.5], [1.0, 1.0], [0.0, 0.0]])).all()
    assert tm.forbidden(np.array([[-2.5, -2.5], [5.0, 5.0]])).tolist() == [False, True]
    tm.require_swept = False
    assert not tm.forbidden(np.array([[5.0, 5.0]]))[0]
    with pytest.raises(ValueError, match="polygon"):
        tm.mark_swept_polygon([(0, 0), (1, 1), (2, 2)])


def test_placement_margin_grows_the_safety_disc_for_the_search_only() -> None:
    """The foothold search keeps planned feet ``GaitParams.placement_margin`` (5 mm) outside
    every safety circle; the terrain's own criterion (a foot centre may touch the circle,
    thesis 3.11) is unchanged."""
    tm = TerrainMap()
    tm.add_forbidden(0.0, 0.0, 0.025, 0.075)
    m = GaitParams().placement_margin
    assert m == 0.005
    pts = np.array([[0.074, 0.0], [0.076, 0.0], [0.0, 0.0799], [0.0, 0.0801]])
    assert tm.forbidden(pts).tolist() == [True, False, False, False]
    assert tm.forbidden(pts, m).tolist() == [True, True, True, False]
    with pytest.raises(ValueError, match="margin"):
        tm.forbidden(pts, -0.001)
