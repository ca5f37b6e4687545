"""The detection model: signal and probability vs metal mass, depth, head height (seeded)."""

import numpy as np
import pytest
from scipy.stats import binomtest

from sim.detector import (
    DetectorParams,
    DetectorSim,
    SweptTruth,
    detectable,
    detection_probability,
    signal_strength,
)
from sim.minefield import BuriedObject, Minefield, ObjectKind

P = DetectorParams()


def test_signal_hand_worked() -> None:
    # 1 g at 0.05 m depth, head 0.05 m above, straight over it, R_c = 0.08 m:
    # s = 67 / (1 + 0.10²/0.08²)³ = 67 / 2.5625³ = 67 / 16.826 = 3.982
    assert signal_strength(1.0, 0.05, 0.05, 0.0, P) == pytest.approx(67 / 2.5625**3)
    assert signal_strength(1.0, 0.05, 0.05, 0.0, P) == pytest.approx(3.982, abs=1e-3)
    # Superposition is linear in metal mass.
    assert signal_strength(2.0, 0.05, 0.05, 0.0, P) == pytest.approx(2 * 67 / 2.5625**3)


def test_probability_monotone_in_mass_depth_height_and_offset() -> None:
    m = np.geomspace(0.05, 20, 30)
    p_m = detection_probability(m, 0.05, 0.05, 0.05, P)
    assert np.all(np.diff(p_m) >= 0) and p_m[0] < 0.01 and p_m[-1] > 0.999
    z = np.linspace(0.0, 0.2, 30)
    p_z = detection_probability(1.0, z, 0.05, 0.0, P)
    assert np.all(np.diff(p_z) <= 0) and p_z[0] > 0.999 and p_z[-1] < 0.01
    h = np.linspace(0.02, 0.3, 30)
    assert np.all(np.diff(detection_probability(1.0, 0.05, h, 0.0, P)) <= 0)
    rho = np.linspace(0.0, 0.3, 30)
    assert np.all(np.diff(detection_probability(1.0, 0.05, 0.05, rho, P)) <= 0)
    # At s = τ the sample is a coin toss.
    q = (67 * 1.0 / P.threshold) ** (1 / 3) - 1.0   # (1 + d²/R²)³ = 67 → d
    d = P.coil_radius_m * np.sqrt(q)
    assert detection_probability(1.0, d - 0.05, 0.05, 0.0, P) == pytest.approx(0.5)


def test_detectable_threshold() -> None:
    # Rated: ≥ τ + 3σ at the footprint edge (0.075 m) with the head at the top of its band.
    s_edge = signal_strength(1.0, 0.05, P.head_height_band_m[1], 0.075, P)
    assert bool(detectable(1.0, 0.05, 0.075, P)) == (s_edge >= 1.0 + 3 * 0.15)
    assert bool(detectable(20.0, 0.05, 0.075, P))
    assert not bool(detectable(0.1, 0.08, 0.075, P))


def _field(objs: list[BuriedObject]) -> Minefield:
    return Minefield(((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)), tuple(objs))


def test_sampled_hit_rate_matches_the_model() -> None:
    # An object placed where P(hit) ≈ 0.5: the seeded empirical rate agrees (binomial test).
    params = DetectorParams(head_height_sigma_m=0.0)
    obj = BuriedObject(0.0, 0.0, 0.05, 0.3, 0.04)
    det = DetectorSim(_field([obj]), params, seed=3)
    rho = np.linspace(0.0, 0.1, 200)
    p = detection_probability(0.3, 0.05, params.head_height_m, rho, params)
    i = int(np.argmin(np.abs(p - 0.5)))
    xy = np.tile([rho[i], 0.0], (4000, 1))
    s, h = det.sense(xy)
    assert np.all(h == params.head_height_m)
    hits = int(np.sum(s >= params.threshold))
    assert binomtest(hits, 4000, float(p[i])).pvalue > 1e-3


def test_clutter_makes_false_alarms_and_noise_alone_does_not() -> None:
    big = BuriedObject(0.0, 0.0, 0.01, 5.0, 0.01, ObjectKind.CLUTTER)
    tiny = BuriedObject(0.0, 0.0, 0.03, 0.02, 0.01, ObjectKind.CLUTTER)
    xy = np.column_stack([np.linspace(-0.2, 0.2, 400), np.zeros(400)])
    s_big, _ = DetectorSim(_field([big]), seed=1).sense(xy)
    s_tiny, _ = DetectorSim(_field([tiny]), seed=1).sense(xy)
    s_none, _ = DetectorSim(_field([]), seed=1).sense(xy)
    assert np.sum(s_big >= 1.0) > 20
    assert np.sum(s_tiny >= 1.0) == 0
    assert np.sum(s_none >= 1.0) == 0
    # Same seed, same readings.
    again, _ = DetectorSim(_field([big]), seed=1).sense(xy)
    assert np.array_equal(s_big, again)


def test_signals_of_two_objects_add() -> None:
    params = DetectorParams(noise_sigma=0.0, head_height_sigma_m=0.0)
    a = BuriedObject(0.0, 0.0, 0.03, 1.0, 0.04)
    b = BuriedObject(0.1, 0.0, 0.05, 2.0, 0.04)
    xy = np.array([[0.05, 0.02]])
    s_ab, _ = DetectorSim(_field([a, b]), params).sense(xy)
    s_a, _ = DetectorSim(_field([a]), params).sense(xy)
    s_b, _ = DetectorSim(_field([b]), params).sense(xy)
    assert s_ab[0] == pytest.approx(s_a[0] + s_b[0])
    assert s_a[0] == pytest.approx(signal_strength(1.0, 0.03, 0.05, np.hypot(0.05, 0.02),
                                                   params))


def test_params_validate_names_the_parameter() -> None:
    with pytest.raises(ValueError, match="coil_radius_m"):
        DetectorParams(coil_radius_m=0.0).validate()
    with pytest.raises(ValueError, match="head_height_band_m"):
        DetectorParams(head_height_band_m=(0.06, 0.08)).validate()


def test_swept_truth_is_the_rated_footprint_around_the_true_head_track() -> None:
    st = SweptTruth(0.075)
    # A pass across a tile corner (negative coordinates too), samples 1 cm apart.
    xs = np.arange(-0.6, 0.6, 0.01)
    st.mark(np.column_stack([xs, np.full(len(xs), -1.28)]))
    probe = np.array([[0.0, -1.28], [0.3, -1.28 + 0.06], [-0.3, -1.28 - 0.06],
                      [0.0, -1.28 + 0.075], [0.0, -1.28 - 0.08], [0.7, -1.28], [0.0, 0.0]])
    # Cells wholly inside 0.075 m of a sample (a cell's centre within 0.075 − 0.007 m).
    assert st.swept(probe).tolist() == [True, True, True, False, False, False, False]
    assert st.swept(probe.reshape(7, 1, 2)).shape == (7, 1)
    with pytest.raises(ValueError, match="radius_m"):
        SweptTruth(0.0)
