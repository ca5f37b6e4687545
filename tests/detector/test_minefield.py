"""The minefield world: scenario entries, seeded generators (uniform and clustered)."""

import numpy as np
import pytest

from sim.minefield import (
    DEFAULT_MINE_RADIUS_M,
    Minefield,
    MinefieldParams,
    ObjectKind,
    generate_minefield,
)

FIELD = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]


def test_scenario_entries_of_the_design_contract() -> None:
    # The example of DESIGN "Headless scenario runner".
    mf = Minefield.from_scenario({
        "field": [[0, 0], [4, 0], [4, 3], [0, 3]],
        "mines": [{"x": 2.0, "y": 1.1, "depth_m": 0.05, "metal_g": 1.0}],
        "clutter": [{"x": 3.1, "y": 0.4, "metal_g": 0.5}],
    })
    assert len(mf.mines) == 1 and len(mf.clutter) == 1
    m = mf.mines[0]
    assert (m.x, m.y, m.depth_m, m.metal_g, m.radius_m) == (2.0, 1.1, 0.05, 1.0,
                                                            DEFAULT_MINE_RADIUS_M)
    assert mf.clutter[0].kind is ObjectKind.CLUTTER
    assert mf.is_mine.tolist() == [True, False]
    # A foot at the mine's edge is "on" it; just outside is not.
    assert mf.mines_near(np.array([[2.0 + 0.039, 1.1], [2.0 + 0.041, 1.1]])).tolist() == [
        True, False]


@pytest.mark.parametrize(
    ("scenario", "message"),
    [
        ({"mines": [{"x": 1, "y": 1}, {"y": 2}]}, "mines[1] lacks 'x'"),
        ({"mines": [{"x": 1, "y": 1, "depth_m": -0.1}]}, "mines[0]: mine.depth_m"),
        ({"clutter": [{"x": 1, "y": 1, "metal_g": "lots"}]}, "clutter[0]"),
        ({"mines": {"x": 1}}, "mines must be a list"),
        ({"field": [[0, 0], [1, 1]]}, "field must be a list of >= 3"),
    ],
)
def test_bad_scenario_entries_name_the_problem(scenario: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("[", r"\[").replace("]", r"\]")):
        Minefield.from_scenario(scenario)


def test_generator_is_seeded_and_respects_the_field() -> None:
    p = MinefieldParams(mine_density=0.3, clutter_density=0.5)
    a = generate_minefield(FIELD, p, seed=7)
    b = generate_minefield(FIELD, p, seed=7)
    c = generate_minefield(FIELD, p, seed=8)
    assert a.objects == b.objects
    assert a.objects != c.objects
    assert np.all(a.inside_field(a.positions))
    margin = p.edge_margin_m
    assert np.all((a.positions >= margin - 1e-9) & (a.positions <= 10 - margin + 1e-9))
    mines = a.positions[a.is_mine]
    r = a.radii[a.is_mine]
    d = np.linalg.norm(mines[:, None] - mines[None], axis=-1)
    gap = d - r[:, None] - r[None, :]
    np.fill_diagonal(gap, np.inf)
    assert gap.min() >= p.min_separation_m - 1e-9
    lo, hi = p.metal_g
    assert np.all((a.metal[a.is_mine] >= lo) & (a.metal[a.is_mine] <= hi))


def test_mine_count_follows_the_density() -> None:
    # 100 m² at 0.3 mines/m²: Poisson(30); over 20 seeds the mean is within 4 σ/√20.
    p = MinefieldParams(mine_density=0.3, clutter_density=0.0, min_separation_m=0.0)
    counts = [len(generate_minefield(FIELD, p, seed=s).mines) for s in range(20)]
    assert abs(np.mean(counts) - 30.0) < 4 * np.sqrt(30.0 / 20)


def _mean_nearest_neighbour(xy: np.ndarray) -> float:
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return float(d.min(axis=1).mean())


def test_clustered_laying_is_clumped() -> None:
    # Clark–Evans: uniform laying gives a mean nearest-neighbour distance ≈ 0.5/√λ
    # (0.5/√0.5 = 0.71 m); 3 patches of σ = 0.4 m pull mines much closer together.
    uni = MinefieldParams(mine_density=0.5, clutter_density=0.0, min_separation_m=0.0)
    clu = MinefieldParams(mine_density=0.5, clutter_density=0.0, clusters=3,
                          cluster_sigma_m=0.4, min_separation_m=0.0)
    nn_u = np.mean([_mean_nearest_neighbour(generate_minefield(FIELD, uni, seed=s).positions)
                    for s in range(5)])
    nn_c = np.mean([_mean_nearest_neighbour(generate_minefield(FIELD, clu, seed=s).positions)
                    for s in range(5)])
    assert nn_u == pytest.approx(0.5 / np.sqrt(0.5), rel=0.25)
    assert nn_c < 0.6 * nn_u


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"mine_density": -1}, "mine_density"), ({"clusters": -1}, "clusters"),
     ({"depth_m": (0.1, 0.0)}, "depth_m"), ({"metal_g": (0.0, 1.0)}, "metal_g"),
     ({"cluster_sigma_m": 0}, "cluster_sigma_m")],
)
def test_params_validate_names_the_parameter(kwargs: dict, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        MinefieldParams(**kwargs).validate()
