"""The swept ground a foot needs around it grows with the pose's uncertainty (stop 30): the
robot's swept map is drawn through its pose estimate, so the head's estimated place can be
off its true one by the EKF's position error plus its yaw error times the arm's lever (rough
ground, MuJoCo, the 6 m × 5 m field, seed 5: p95 2.8 cm, max 4.0 cm; a foot landed on ground
the head had truly missed with the fixed 0.02 m margin)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_server.detection import DetectionPipeline
from robot_server.gait.terrain import TerrainMap
from robot_server.model import SILO6
from robot_server.scanning import SweepParams
from sim.run import prepare
from sim.scenario import parse_scenario


def pipeline(**sweep) -> DetectionPipeline:
    return DetectionPipeline(SILO6(), TerrainMap(require_swept=True),
                             sweep=SweepParams(**sweep))


def test_margin_is_the_base_plus_one_sigma_of_the_head_at_a_pass_far_end() -> None:
    det = pipeline()
    p = det.sweep_params
    arm = det.unit.merger.params.arm_sigma_m
    # A certain pose: only the arm's own σ.
    assert det.swept_margin(np.zeros((3, 3)), 0.0) == pytest.approx(p.swept_margin_m + arm)
    # RTK-like: σ_xy 1 cm, σ_yaw 0.56°, heading 0: the yaw error moves the far corner
    # h = (0.78, 0.58) m along (−0.58, 0.78), a rank-one term of norm |h| σ_ψ on top of the
    # isotropic σ_xy² + σ_arm²: the largest axis is √(σ_xy² + |h|² σ_ψ² + σ_arm²).
    s_xy, s_yaw = 0.01, math.radians(0.56)
    P = np.diag([s_xy**2, s_xy**2, s_yaw**2])
    lever = math.hypot(p.line_x_max_m, p.half_width_m)
    want = math.sqrt(s_xy**2 + (lever * s_yaw) ** 2 + arm**2)
    assert det.swept_margin(P, 0.0) == pytest.approx(p.swept_margin_m + want, rel=1e-9)
    # Turned a quarter the same σ (the covariance is isotropic in x, y).
    assert det.swept_margin(P, math.pi / 2) == pytest.approx(det.swept_margin(P, 0.0))
    # The σ count scales the pose's share; 0 restores the fixed margin (plus nothing).
    # A position–yaw correlation makes one far corner worse than the other: the larger.
    Pc = P.copy()
    Pc[0, 2] = Pc[2, 0] = 0.9 * s_xy * s_yaw
    worst = max(det.swept_margin(Pc, 0.0), det.swept_margin(Pc, math.pi))
    assert det.swept_margin(Pc, 0.0) == pytest.approx(worst)
    # No number, or a huge one: capped (no swept ground to stand on; the probes bounded).
    assert det.swept_margin(np.full((3, 3), np.nan), 0.0) == det.MAX_SWEPT_MARGIN_M
    assert det.swept_margin(np.diag([4.0, 4.0, 0.1]), 0.0) == det.MAX_SWEPT_MARGIN_M
    det0 = pipeline(swept_margin_sigmas=0.0)
    assert det0.swept_margin(P, 0.0) == pytest.approx(p.swept_margin_m)
    with pytest.raises(ValueError, match="swept_margin"):
        SweepParams(swept_margin_m=-0.01).validate(det.unit.arm_sweep.arm)


def test_the_robot_sets_the_margin_from_its_ekf_every_tick() -> None:
    sc = {"seed": 2, "backend": "kinematic", "duration_s": 30, "localization": "ekf",
          "start": {"x": 0.5, "y": 0.5, "yaw_deg": 0.0}, "sensors": {"detector": {}},
          "speed_mps": 0.02, "mission": {"type": "open_loop", "crab_deg": 0.0}}
    run = prepare(parse_scenario(sc))
    seen = []
    for _ in range(100):
        rec = run.loop.step()
        P = np.asarray(rec.estimate.P, float)[:3, :3]
        want = run.loop.detection.swept_margin(P, float(rec.estimate.yaw))
        seen.append((run.loop.terrain.swept_margin, want))
    got, want = np.array(seen).T
    assert np.allclose(got, want)
    arm = run.loop.detection.unit.merger.params.arm_sigma_m
    assert got.min() > SweepParams().swept_margin_m + arm + 0.005  # the EKF's share
    # A foot 0.035 m inside the edge of swept ground (the raster keeps only whole cells: a
    # foot needs the margin plus ~0.012 m): allowed by the fixed 0.02 m, not now.
    t = run.loop.terrain
    edge = np.array([[10.0, 10.0], [11.0, 10.0], [11.0, 11.0], [10.0, 11.0]])
    t.mark_swept_polygon(edge)
    foot = np.array([10.5, 10.965])
    t.swept_margin = 0.02
    assert not t.forbidden(foot[None])[0]
    t.swept_margin = float(got[-1])
    assert got[-1] > 0.03 and t.forbidden(foot[None])[0]
