"""Merging repeated detections into alarms; pinpointing; forbidden zones."""

import numpy as np
import pytest

from robot_server.alarms import AlarmMerger, AlarmParams, dipole_fit, sigma_radius
from sim.detector import DetectorParams, detectable, signal_strength

DP = DetectorParams()


def _passes(objects: list[tuple[float, float, float, float]], y_lines: np.ndarray,
            noise: float = 0.0, seed: int = 0):
    """Samples of a head sweeping lines x ∈ [-0.6, 0.6] at y = y_lines (one line per 2.4 s,
    0.01 m apart), over point objects (x, y, depth, metal)."""
    rng = np.random.default_rng(seed)
    t, xy = [], []
    for k, y in enumerate(y_lines):
        xs = np.arange(-0.6, 0.6, 0.01)
        if k % 2:
            xs = xs[::-1]
        t.append(k * 2.4 + np.arange(len(xs)) * 0.02)
        xy.append(np.column_stack([xs, np.full(len(xs), y)]))
    t, xy = np.concatenate(t), np.vstack(xy)
    s = np.zeros(len(t))
    for ox, oy, depth, metal in objects:
        rho = np.hypot(xy[:, 0] - ox, xy[:, 1] - oy)
        s += signal_strength(metal, depth, 0.05, rho, DP)
    return t, xy, s + rng.normal(0, noise, len(t))


def _run(merger: AlarmMerger, t, xy, s, cov=None, chunk: int = 5):
    cov = np.eye(2) * 1e-4 if cov is None else cov
    alarms, zones = [], []
    for i in range(0, len(t), chunk):
        r = merger.feed(t[i:i + chunk], xy[i:i + chunk], s[i:i + chunk], cov, 4, 0.8)
        alarms += r.alarms
        zones += [(t[i + chunk - 1 if i + chunk - 1 < len(t) else -1], z) for z in r.zones]
    r = merger.flush()
    zones += [(t[-1], z) for z in r.zones]
    return alarms + list(r.alarms), zones


def test_dipole_fit_is_exact_on_the_model() -> None:
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.1, 0.1, (30, 2)) + [0.31, -0.2]
    s = signal_strength(3.0, 0.04, 0.05, np.hypot(xy[:, 0] - 0.3, xy[:, 1] + 0.21), DP)
    fit = dipole_fit(xy, s)
    assert fit is not None and np.allclose(fit.p0, [0.3, -0.21], atol=1e-9)
    assert np.allclose(fit.signal(xy), s, rtol=1e-9)


def test_one_object_on_several_passes_is_one_alarm() -> None:
    t, xy, s = _passes([(0.1, 0.03, 0.03, 5.0)], np.arange(-0.3, 0.3, 0.12), noise=0.15)
    merger = AlarmMerger()
    alarms, _ = _run(merger, t, xy, s)
    assert len(alarms) == 1
    a = alarms[0]
    assert not hasattr(a, "id")  # identity comes from the outbox only (one alarm identity)
    assert np.hypot(a.x - 0.1, a.y - 0.03) < 0.02
    assert a.hits > 10 and a.fix_quality == 4 and a.hdop == 0.8


def test_two_objects_apart_are_two_alarms() -> None:
    t, xy, s = _passes([(-0.15, 0.0, 0.03, 3.0), (0.15, 0.02, 0.03, 3.0)],
                       np.arange(-0.3, 0.3, 0.12), noise=0.15, seed=2)
    alarms, _ = _run(AlarmMerger(), t, xy, s)
    assert len(alarms) == 2
    got = sorted((a.x, a.y) for a in alarms)
    assert np.hypot(got[0][0] + 0.15, got[0][1]) < 0.03
    assert np.hypot(got[1][0] - 0.15, got[1][1] - 0.02) < 0.03


def test_a_single_spike_is_not_an_alarm() -> None:
    t = np.arange(100) * 0.02
    xy = np.column_stack([np.linspace(0, 1, 100), np.zeros(100)])
    s = np.zeros(100)
    s[40] = 5.0
    alarms, zones = _run(AlarmMerger(), t, xy, s)
    assert alarms == [] and zones == []


def test_repeat_detection_on_the_next_lane_is_dropped() -> None:
    merger = AlarmMerger()
    obj = [(0.0, 0.0, 0.03, 5.0)]
    t, xy, s = _passes(obj, np.arange(-0.3, 0.3, 0.12))
    first, _ = _run(merger, t, xy, s)
    t2, xy2, s2 = _passes(obj, np.arange(-0.25, 0.3, 0.12))
    second, _ = _run(merger, t2 + 100.0, xy2, s2)
    assert len(first) == 1 and second == []
    assert merger.repeats == 1


def test_zones_come_at_once_and_cover_the_object() -> None:
    params = AlarmParams()
    t, xy, s = _passes([(0.2, 0.05, 0.03, 5.0)], np.arange(-0.3, 0.3, 0.12))
    alarms, zones = _run(AlarmMerger(params=params), t, xy, s)
    provisional = [(tz, z) for tz, z in zones]
    assert all(z.source == "alarm" and z.alarm_id is None for _, z in provisional)
    first_hit = t[np.argmax(s >= 1.0)]
    # The first zone arrives within one tick (5 samples, 0.1 s) of the second hit, long
    # before the alarm closes.
    assert provisional and provisional[0][0] - first_hit < 0.2
    # Once the head has crossed the object, the latest provisional zone holds it.
    z = provisional[-1][1]
    assert np.hypot(z.x - 0.2, z.y - 0.05) < z.radius - params.object_radius_m
    # The final zone (once the outbox named the alarm): radius = object radius + k σ,
    # safety disc = radius + margin.
    assert len(alarms) == 1
    final = alarms[0].zone("R1-x-1")
    sig = alarms[0].sigma_m
    assert final.alarm_id == "R1-x-1" and final.source == "alarm"
    assert final.radius == pytest.approx(0.06 + 3 * sig)
    assert final.safety_radius == pytest.approx(final.radius + 0.035)


def test_sigma_combines_pose_and_pinpoint() -> None:
    # Head covariance diag(1e-4, 2e-4) plus pinpoint 0.008² → σ = √(2e-4 + 6.4e-5).
    cov = np.diag([1e-4, 2e-4])
    t, xy, s = _passes([(0.0, 0.0, 0.03, 5.0)], np.arange(-0.3, 0.3, 0.12))
    alarms, _ = _run(AlarmMerger(), t, xy, s, cov=cov)
    assert alarms[0].sigma_m == pytest.approx(np.sqrt(2e-4 + 0.008**2))
    assert sigma_radius(np.array([[1e-4, 0.0], [0.0, 2e-4]])) == pytest.approx(np.sqrt(2e-4))


def test_params_validate_names_the_parameter() -> None:
    with pytest.raises(ValueError, match="low_threshold"):
        AlarmParams(low_threshold=2.0).validate()
    with pytest.raises(ValueError, match="min_hits"):
        AlarmParams(min_hits=0).validate()


def _passes_h(objects, y_lines, seed: int):
    """``_passes`` with the head-height servo error of the detector model (σ 0.01 m clipped
    to the IR band 0.03–0.08 m) and the signal noise σ_n 0.15; returns the heights too."""
    t, xy, _ = _passes([], y_lines)
    rng = np.random.default_rng(seed)
    h = np.clip(0.05 + rng.normal(0, DP.head_height_sigma_m, len(t)), *DP.head_height_band_m)
    s = rng.normal(0, DP.noise_sigma, len(t))
    for ox, oy, depth, metal in objects:
        s += signal_strength(metal, depth, h, np.hypot(xy[:, 0] - ox, xy[:, 1] - oy), DP)
    return t, xy, s, h


def _run_h(merger: AlarmMerger, t, xy, s, h, chunk: int = 5):
    cov = np.eye(2) * 2.5e-5
    alarms = []
    for i in range(0, len(t), chunk):
        alarms += merger.feed(t[i:i + chunk], xy[i:i + chunk], s[i:i + chunk], cov, 4, 0.8,
                              head_height=h[i:i + chunk]).alarms
    return alarms + list(merger.flush().alarms)


@pytest.mark.parametrize("seed", range(4))
def test_a_strong_shallow_object_gives_one_alarm_despite_height_noise(seed: int) -> None:
    # 20 g at 1 cm reads ~300 τ: the head-height servo error alone moves it by ~30 %, the
    # residuals that used to come out as spurious alarms ~0.1 m away.
    t, xy, s, h = _passes_h([(0.05, 0.02, 0.01, 20.0)], np.arange(-0.3, 0.3, 0.12), seed)
    alarms = _run_h(AlarmMerger(), t, xy, s, h)
    assert len(alarms) == 1
    assert np.hypot(alarms[0].x - 0.05, alarms[0].y - 0.02) < 0.02  # thesis ±0.02 m


@pytest.mark.parametrize("seed", range(4))
def test_a_weak_mine_beside_a_strong_object_is_located(seed: int) -> None:
    # A rated 2 g mine at 3 cm (2.5 τ at the edge of the footprint, peak ~17 τ) 0.13 m from
    # 20 g of shallow clutter (peak ~300 τ, ~18 τ under the mine): the joint fit models the
    # clutter's tail under the mine instead of subtracting a separately fitted clutter.
    objs = [(0.0, 0.0, 0.01, 20.0), (0.12, 0.05, 0.03, 2.0)]
    assert detectable(2.0, 0.03, 0.075, DP)
    t, xy, s, h = _passes_h(objs, np.arange(-0.3, 0.3, 0.12), seed + 10)
    alarms = _run_h(AlarmMerger(), t, xy, s, h)
    assert len(alarms) == 2
    for ox, oy, _, _ in objs:
        d = min(np.hypot(a.x - ox, a.y - oy) for a in alarms)
        assert d < 0.02
    assert all(0.008 <= a.sigma_m < 0.02 for a in alarms)


def test_an_object_swept_without_end_is_alarmed_once_and_gets_no_more_zones() -> None:
    # A robot held beside a mine (waiting for a foothold) keeps its arm sweeping the same
    # passes: samples never stop, so "no sample for close_after_s" never closes the
    # cluster. It closes at max_open_s; later passes are repeats of that alarm and pile no
    # provisional zones (twice the alarm's size) around it — those held the robot for good
    # on the 30 m² mines-where-they-hurt survey (issue 13).
    params = AlarmParams()
    obj = [(0.1, 0.0, 0.03, 5.0)]
    t1, xy1, s1 = _passes(obj, np.arange(-0.12, 0.13, 0.12))  # 3 passes, 7.2 s
    cycles = int(np.ceil(2 * params.max_open_s / 7.2))
    t = np.concatenate([t1 + k * 7.2 for k in range(cycles)])
    xy, s = np.vstack([xy1] * cycles), np.concatenate([s1] * cycles)
    merger = AlarmMerger(params=params)
    alarms, zones, withdrawn = [], [], []
    for i in range(0, len(t), 5):
        r = merger.feed(t[i:i + 5], xy[i:i + 5], s[i:i + 5], np.eye(2) * 1e-4, 4, 0.8)
        alarms += [(t[min(i + 4, len(t) - 1)], a) for a in r.alarms]
        zones += [(t[min(i + 4, len(t) - 1)], z) for z in r.zones]
        withdrawn += r.withdrawn
    r = merger.flush()
    withdrawn += r.withdrawn
    assert len(alarms) == 1 and r.alarms == (), "one object, one alarm, however long swept"
    t_alarm, a = alarms[0]
    first_hit = t[np.argmax(s >= params.threshold)]
    assert t_alarm <= first_hit + params.max_open_s + 0.2 < t[-1] - params.max_open_s
    assert np.hypot(a.x - 0.1, a.y) < 0.02
    late = [(tz, z) for tz, z in zones if tz >= t_alarm]
    # Passes beside the object still rise to a local maximum of their own; none of those
    # zones sits on the alarmed object, and each goes when its cluster closes as a repeat
    # of the alarm — a pass-end or vague peak too, which otherwise keeps its zones for a
    # better pass: the alarm's final zone holds the ground.
    assert late and all(np.hypot(z.x - a.x, z.y - a.y) >= params.duplicate_radius_m
                        for _, z in late)
    assert all(z in withdrawn for _, z in late)
    assert merger.repeats >= 1



def test_zones_kept_for_waiting_objects_go_when_each_is_located() -> None:
    # Two objects first seen at a pass end (their peaks wait for a pass that reaches over
    # them, their provisional zones are kept), then the second swept properly: its kept
    # zones go, the first object's stay (it still waits).
    obj = [(0.0, 0.0, 0.03, 5.0)]  # each object at x = 0 and 3 m: passes shifted
    merger = AlarmMerger()
    zones, withdrawn, alarms = [], [], []

    def run(t, xy, s, edge=False):
        for i in range(0, len(t), 5):
            r = merger.feed(t[i:i + 5], xy[i:i + 5], s[i:i + 5], np.eye(2) * 1e-4, 4, 0.8,
                            at_edge=np.full(len(t[i:i + 5]), edge))
            zones.extend(r.zones)
            withdrawn.extend(r.withdrawn)
            alarms.extend(r.alarms)

    t, xy, s = _passes(obj, np.arange(-0.3, 0.3, 0.12))
    for k, x0 in enumerate((0.0, 3.0)):
        run(t + 20.0 * k, xy + [x0, 0.0], s, edge=True)
    run(np.array([50.0]), np.array([[10.0, 0.0]]), np.zeros(1))  # both clusters close
    assert not alarms and len(merger._kept) == 2
    kept_a = list(merger._kept[0][1])
    assert kept_a and merger._kept[1][1]
    run(t + 60.0, xy + [3.0, 0.0], s)
    run(np.array([90.0]), np.array([[10.0, 0.0]]), np.zeros(1))
    assert len(alarms) == 1 and np.hypot(alarms[0].x - 3.0, alarms[0].y) < 0.02
    assert len(merger._kept) == 1 and merger._kept[0][1] == kept_a
    assert not any(z in withdrawn for z in kept_a)
    # The mission ends and no pass has located the first: it is reported all the same (the
    # 6 m × 5 m survey, seed 0: a rated mine beside a re-planned lane, seen at three pass
    # ends, was on no map), its spread grown by coil / √12 for the truncated response.
    end = merger.flush()
    assert len(end.alarms) == 1 and np.hypot(end.alarms[0].x, end.alarms[0].y) < 0.02
    assert end.alarms[0].sigma_m >= AlarmParams().coil_radius_m / np.sqrt(12)
    assert merger.edge_reported == 1 and merger.flush().alarms == ()


def test_an_object_vague_twice_is_reported_at_the_second_look() -> None:
    # Two passes on one side of an object locate it vaguely (σ above max_fit_sigma_m): it
    # waits for the coming passes. A robot held beside it sweeps the same side again: the
    # second look is no better, and waiting longer only piled provisional zones round it
    # (the 10 m survey, seed 0: eleven). It is reported then, the better of the two looks.
    params = AlarmParams()
    t, xy, s = _passes([(0.0, 0.0, 0.03, 5.0)], np.array([0.06, 0.07]))
    merger = AlarmMerger(params)
    alarms = []

    def look(t0: float) -> None:
        for i in range(0, len(t), 5):
            alarms.extend(merger.feed(t[i:i + 5] + t0, xy[i:i + 5], s[i:i + 5],
                                      np.eye(2) * 1e-4, 4, 0.8).alarms)
        alarms.extend(merger.feed(np.array([t0 + 40.0]), np.array([[10.0, 0.0]]), np.zeros(1),
                                  np.eye(2) * 1e-4, 4, 0.8).alarms)

    look(0.0)
    assert not alarms and len(merger._deferred) == 1
    assert sigma_radius(merger._deferred[0][3]) > params.max_fit_sigma_m
    look(60.0)
    assert len(alarms) == 1 and not merger._deferred
    assert np.hypot(alarms[0].x, alarms[0].y) < 0.05
    assert merger.flush().alarms == ()
