"""The true world: terrain shapes, forbidden zones (thesis 3.12 radii), obstacles."""

import numpy as np
import pytest

from sim.world import Terrain, TerrainSpec, World


def test_flat_terrain_is_base_height() -> None:
    t = Terrain(TerrainSpec("flat", base_z=0.3))
    xy = np.random.default_rng(0).uniform(-10, 10, (50, 2))
    assert np.all(t.height(xy) == 0.3)
    assert t.height(np.zeros(2)).shape == ()


def test_slope_rises_along_its_direction() -> None:
    t = Terrain(TerrainSpec("slope", slope_deg=10.0, direction_deg=90.0))
    # Rising north at tan(10°) ≈ 0.1763 m per m; flat along east.
    assert t.height(np.array([0.0, 2.0])) == pytest.approx(2 * np.tan(np.deg2rad(10)))
    assert t.height(np.array([5.0, 0.0])) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(t.gradient(np.array([1.0, 1.0])), [0.0, np.tan(np.deg2rad(10))],
                               atol=1e-12)


def test_rough_terrain_is_seeded_smooth_and_has_its_amplitude() -> None:
    spec = TerrainSpec("rough", amplitude_m=0.05, wavelength_m=1.0, seed=7)
    a, b = Terrain(spec), Terrain(spec)
    c = Terrain(TerrainSpec("rough", amplitude_m=0.05, wavelength_m=1.0, seed=8))
    xy = np.random.default_rng(1).uniform(-50, 50, (20000, 2))
    ha = a.height(xy)
    assert np.array_equal(ha, b.height(xy))
    assert not np.allclose(ha, c.height(xy))
    # RMS height = A = 0.05 m (16 waves of amplitude A·√(2/16); sampling error ~1 %).
    assert np.sqrt(np.mean(ha**2)) == pytest.approx(0.05, rel=0.05)
    # Smooth: the analytic gradient matches central differences.
    p = xy[:20]
    e = 1e-6
    fd = np.stack([(a.height(p + [e, 0]) - a.height(p - [e, 0])) / (2 * e),
                   (a.height(p + [0, e]) - a.height(p - [0, e])) / (2 * e)], -1)
    np.testing.assert_allclose(a.gradient(p), fd, atol=1e-6)


@pytest.mark.parametrize(
    ("spec", "name"),
    [
        (TerrainSpec("bumpy"), "terrain.type"),  # type: ignore[arg-type]
        (TerrainSpec("slope", slope_deg=45), "terrain.slope_deg"),
        (TerrainSpec("rough", amplitude_m=-0.1), "terrain.amplitude_m"),
        (TerrainSpec("rough", amplitude_m=0.01, wavelength_m=0.0), "terrain.wavelength_m"),
    ],
)
def test_terrain_validation_names_the_parameter(spec: TerrainSpec, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        spec.validate()


def test_forbidden_default_safety_is_three_radii_as_in_the_real_robot_test() -> None:
    # Thesis 3.12: 0.05 m forbidden discs inside 0.15 m safety discs → radii 0.025 / 0.075.
    w = World.build(forbidden=[{"x": 1.0, "y": 0.2, "radius_m": 0.025},
                               {"x": 2.0, "y": 0.0, "radius_m": 0.02, "safety_m": 0.05}])
    z = w.forbidden[0]
    assert (z.x, z.y, z.radius_m) == (1.0, 0.2, 0.025)
    assert z.safety_m == pytest.approx(0.075, abs=1e-15)
    assert w.forbidden[1].safety_m == 0.05
    pts = np.array([[1.0, 0.22], [1.0, 0.26], [1.0, 0.3], [2.04, 0.0]])
    assert w.in_forbidden(pts).tolist() == [True, False, False, False]
    assert w.in_forbidden(pts, safety=True).tolist() == [True, True, False, True]
    np.testing.assert_allclose(w.forbidden_distance(pts[:2]), [-0.005, 0.035], atol=1e-12)


def test_obstacles_and_field_polygons() -> None:
    w = World.build(field=[[0, 0], [4, 0], [4, 3], [0, 3]],
                    obstacles=[{"polygon": [[1.5, 1.5], [2, 1.5], [2, 2], [1.5, 2]]}])
    assert w.field is not None and w.field.area == pytest.approx(12.0)
    assert w.in_obstacle(np.array([[1.7, 1.7], [0.5, 0.5]])).tolist() == [True, False]
    with pytest.raises(ValueError, match="polygon"):
        World.build(obstacles=[[[0, 0], [1, 1], [2, 2]]])
