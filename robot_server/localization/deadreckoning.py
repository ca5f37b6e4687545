"""Dead reckoning (thesis 6.2.1–6.2.2): dr1 = leg odometry distances + compass heading;
dr2 = dr1 + the inclinometer "roll method" for the sideways slides that joint backlash causes
at tripod changes (eq. 6.8).

Roll method (6.2.2). Gait states from the contacts: ``support`` (six feet down), ``tripod1``
(legs 1, 4, 5 in transfer), ``tripod2`` (legs 2, 3, 6 in transfer). At each state change,
Δroll = (last roll of the previous state) − (roll of the new state), and the body slid sideways by

    d = sign(Δroll) · K_d · (|Δroll| − θ_threshold[state])    if |Δroll| > θ_threshold[state]

(eq. 6.8 with the sign giving the side, K_d = 1.37 m/rad; + = body left). The slide happens
when a tripod is lifted and the roll returns when it lands (the slide stays), so by default
only tripod states are corrected (``correct_states``); thresholds are measured for all three
states by ``calibrate_roll_thresholds`` from a recording with the body on a stand and the legs
moving in the air, the mean |Δroll| per state, like the thesis's Fig. 6.12.

"Last roll" of a state is the mean of its last ``tail_samples`` inclinometer readings; "roll of
the new state" the mean of its first ``tail_samples`` readings, so the slide is applied
``tail_samples`` frames after the lift (0.3 s at 10 Hz) instead of at the end of the transfer:
with RTK updating in between, a late correction would re-apply a slide the DGPS had already
seen. The thresholds belong to the state entered. The
thesis also passed the roll through the eq. 6.3 filter; at a 10 Hz control rate that filter's
≈3 s group delay is longer than a tripod transfer and shrinks Δroll, so it is optional
(``filter_roll``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Annotated, Literal

import numpy as np
from msgspec import Meta

from robot_server import config
from robot_server.localization.heading import (
    CompassCalibration,
    HeadingFilter,
    HeadingFilterConfig,
    wrap_scalar,
)
from robot_server.localization.integrity import ALERT_LIMIT_M, protection_level
from robot_server.localization.odometry import (
    DeadReckoningNoise,
    LegOdometry,
    PoseEstimate,
    compose,
    sigma_xy,
    world_covariance,
)
from robot_server.model import SILO6, TRIPODS
from robot_server.port import SensorFrame

GaitState = Literal["support", "tripod1", "tripod2"]
GAIT_STATES: tuple[GaitState, ...] = ("support", "tripod1", "tripod2")
K_D = 1.37
"""K_d of eq. 6.8 [m/rad]: sideways slide per radian of roll change."""


def gait_state(contact: np.ndarray) -> GaitState:
    """Roll-method gait state from the contacts (6,) bool: ``support`` when all feet are down,
    else the tripod with more feet in the air."""
    up = ~np.asarray(contact, bool)
    if not up.any():
        return "support"
    n1 = int(up[list(TRIPODS[0])].sum())
    n2 = int(up[list(TRIPODS[1])].sum())
    return "tripod1" if n1 >= n2 else "tripod2"


@dataclass(frozen=True)
class RollMethodConfig:
    """Roll method parameters (eq. 6.8).

    - ``kd_m_per_rad`` [m/rad] > 0: K_d (1.37).
    - ``thresholds_rad`` {state: θ_threshold [rad] ≥ 0}: from ``calibrate_roll_thresholds``.
    - ``correct_states``: states whose Δroll produces a slide (the tripod states by default).
    - ``tail_samples`` ≥ 1: readings averaged for a state's "last roll".
    - ``settle_samples`` ≥ 0: readings of the new state skipped before its roll is averaged
      (frames: 8 = 0.8 s at 10 Hz, 2.7 time constants of the AccuStar's 0.3 s). The lift's
      own sideways acceleration reaches a liquid inclinometer (it reads tilt + a/g, issue 14)
      as a transient that corrupts the first readings; the roll offset of the yielding leg
      lasts the whole transfer, so waiting reads it clean (thesis 6.2.2: the *last* roll of
      the new state). If the state ends sooner, its last ``tail_samples`` readings are used.
    - ``filter_roll``: pass the roll through the eq. 6.3 filter first (the thesis did).
    """

    kd_m_per_rad: Annotated[float, Meta(gt=0.0, description=
                            "K_d, slide per roll change (eq. 6.8) [m/rad]")] = K_D
    thresholds_rad: Annotated[dict[str, Annotated[float, Meta(ge=0.0)]], Meta(description=
                              "θ_threshold per gait state [rad]")] = field(
        default_factory=lambda: {"support": 1.0e-4, "tripod1": 1.0e-4, "tripod2": 1.0e-4}
    )
    correct_states: Annotated[tuple[GaitState, ...], Meta(description=
                              "states whose Δroll produces a slide")] = ("tripod1", "tripod2")
    tail_samples: Annotated[int, Meta(ge=1, description=
                            "readings averaged for a state's last roll")] = 3
    settle_samples: Annotated[int, Meta(ge=0, description=
                              "readings of a new state skipped before averaging")] = 8
    filter_roll: Annotated[bool, Meta(description=
                           "pass the roll through the eq. 6.3 filter first")] = False

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad parameter."""
        config.check(self, "roll_method")
        for s in GAIT_STATES:
            v = self.thresholds_rad.get(s)
            if v is None or not np.isfinite(v):
                raise ValueError(f"roll_method.thresholds_rad[{s!r}] must be >= 0 rad, got {v}")


def slide_from_roll(delta_roll: float, threshold: float, kd: float = K_D) -> float:
    """Sideways slide d [m] (+ = body left) from a roll change Δroll [rad] (eq. 6.8):
    sign(Δroll)·K_d·(|Δroll| − θ_threshold), 0 when |Δroll| ≤ θ_threshold."""
    a = abs(delta_roll)
    if a <= threshold:
        return 0.0
    return float(np.sign(delta_roll) * kd * (a - threshold))


class RollMethod:
    """Stateful roll method: feed (contact, roll) each frame; returns the slide [m] detected in
    this frame (non-zero only once per state change)."""

    def __init__(self, config: RollMethodConfig | None = None) -> None:
        self.config = config or RollMethodConfig()
        self.config.validate()
        self.state: GaitState | None = None
        self._tail: deque[float] = deque(maxlen=self.config.tail_samples)
        self._head: list[float] = []
        self._last_prev: float | None = None
        """Last roll of the state before the current one."""
        self._decided = True
        self._n = 0
        """Readings of the current state so far."""
        self._filter = HeadingFilter(HeadingFilterConfig()) if self.config.filter_roll else None
        self.last_delta_roll = float("nan")
        self.total_slide_m = 0.0

    def step_state(self, state: GaitState, roll: float) -> tuple[GaitState | None, float]:
        """Advance with an explicit gait state. Returns (state, Δroll [rad]) once per entered
        state — ``settle_samples + tail_samples`` frames after the change, or at the change
        after it if that state was shorter — else (None, nan)."""
        if self._filter is not None:
            roll = self._filter.update(roll)
        out: tuple[GaitState | None, float] = (None, float("nan"))
        if self.state is not None and state != self.state:
            if not self._decided and self._last_prev is not None and (self._head or self._tail):
                now = self._head or list(self._tail)  # the most settled readings there are
                out = (self.state, self._last_prev - sum(now) / len(now))
            self._last_prev = sum(self._tail) / len(self._tail) if self._tail else None
            self._tail.clear()
            self._head = []
            self._decided = False
            self._n = 0
        self.state = state
        self._tail.append(float(roll))
        self._n += 1
        if not self._decided and self._n > self.config.settle_samples:
            self._head.append(float(roll))
            if len(self._head) >= self.config.tail_samples and self._last_prev is not None:
                self._decided = True
                out = (state, self._last_prev - sum(self._head) / len(self._head))
        return out

    def update(self, contact: np.ndarray, roll: float) -> float:
        """Slide [m] (+ = body left) detected in this frame (eq. 6.8)."""
        entered, delta = self.step_state(gait_state(contact), roll)
        if entered is None or entered not in self.config.correct_states:
            return 0.0
        self.last_delta_roll = delta
        d = slide_from_roll(delta, self.config.thresholds_rad[entered], self.config.kd_m_per_rad)
        self.total_slide_m += d
        return d


def calibrate_roll_thresholds(
    states: Sequence[str], rolls: np.ndarray, tail_samples: int = 3
) -> dict[str, float]:
    """Per-state thresholds θ_threshold [rad] (thesis 6.2.2, Fig. 6.12) from a recording with
    the body resting level on a stand while the legs run the gait in the air: ``states`` (N,)
    the commanded gait state of every sample (contacts read nothing in the air), ``rolls``
    (N,) [rad] inclinometer roll. Each threshold is the mean |Δroll| of the state changes that
    end that state (the thesis's mean of the measured differences)."""
    rolls = np.asarray(rolls, float)
    if len(states) != len(rolls):
        raise ValueError(f"states ({len(states)}) and rolls ({len(rolls)}) differ in length")
    rm = RollMethod(RollMethodConfig(tail_samples=tail_samples))
    deltas: dict[str, list[float]] = {s: [] for s in GAIT_STATES}
    for s, r in zip(states, rolls, strict=True):
        if s not in GAIT_STATES:
            raise ValueError(f"unknown gait state {s!r} (use {GAIT_STATES})")
        entered, delta = rm.step_state(s, float(r))  # type: ignore[arg-type]
        if entered is not None:
            deltas[entered].append(abs(delta))
    missing = [s for s, v in deltas.items() if not v]
    if missing:
        raise ValueError(f"the recording never completes the states {missing}")
    return {s: float(np.mean(v)) for s, v in deltas.items()}


@dataclass(frozen=True)
class DeadReckoningConfig:
    """dr1/dr2 parameters.

    - ``x0``, ``y0`` [m], ``yaw0`` [rad]: initial pose.
    - ``compass``: the calibration (eq. 6.18–6.19); ``heading_filter``: eq. 6.3–6.4.
    - ``heading_var_rad2`` [rad²]: variance reported for the filtered compass heading.
    - ``use_roll_method``: False = dr1, True = dr2; ``roll_method``: its parameters.
    - ``min_support_feet``; ``noise``: body-frame increment noise (erratum 3).
    """

    x0: Annotated[float, Meta(description="initial x [m]")] = 0.0
    y0: Annotated[float, Meta(description="initial y [m]")] = 0.0
    yaw0: Annotated[float, Meta(description="initial yaw [rad]")] = 0.0
    compass: CompassCalibration = field(default_factory=CompassCalibration)
    heading_filter: HeadingFilterConfig = field(default_factory=HeadingFilterConfig)
    heading_var_rad2: Annotated[float, Meta(ge=0.0, description=
                                "variance of the filtered compass heading [rad²]")] = \
        float(np.radians(1.5) ** 2)
    use_roll_method: Annotated[bool, Meta(description="false = dr1, true = dr2")] = False
    roll_method: RollMethodConfig = field(default_factory=RollMethodConfig)
    min_support_feet: Annotated[int, Meta(ge=2, le=6, description=
                                "support feet an increment needs")] = 3
    noise: DeadReckoningNoise = field(default_factory=DeadReckoningNoise)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first bad parameter."""
        config.check(self, "dr")
        self.compass.validate()
        self.heading_filter.validate()
        self.roll_method.validate()
        self.noise.validate()


@dataclass(frozen=True)
class DeadReckoningStep:
    """One dead-reckoning increment: body-frame (``dx_b``, ``dy_b``) [m] including the roll
    method's slide ``slide_m``; ``dyaw_feet`` [rad] from the feet; ``compass_yaw`` [rad] (eq.
    6.18–6.19, nan without compass); ``filtered_yaw`` [rad] (eq. 6.3–6.4); ``lifts`` tripod lifts
    in this frame; ``feet`` support feet used; ``blind_s`` [s] the frame's duration when
    the odometry saw none of its motion (``OdometryStep.blind_s``), else 0."""

    dx_b: float
    dy_b: float
    dyaw_feet: float
    compass_yaw: float
    filtered_yaw: float
    slide_m: float
    lifts: int
    feet: int
    blind_s: float = 0.0


class DeadReckoningFrontEnd:
    """The sensor pipeline shared by dr1/dr2 and the EKF: odometry, compass, roll method."""

    def __init__(self, robot: SILO6, config: DeadReckoningConfig) -> None:
        self.config = config
        self.odometry = LegOdometry(robot, config.min_support_feet)
        self.filter = HeadingFilter(config.heading_filter)
        self.roll = RollMethod(config.roll_method) if config.use_roll_method else None
        self._yaw_feet = config.yaw0

    def step(self, frame: SensorFrame) -> DeadReckoningStep:
        """Process one frame."""
        st = self.odometry.step(frame.joint_angles, frame.contact, frame.t)
        contact = np.asarray(frame.contact, bool)
        self._yaw_feet = wrap_scalar(float(self._yaw_feet + st.dyaw))
        if frame.compass_v is not None:
            cy = float(self.config.compass.heading(*frame.compass_v))
            fy = self.filter.update(cy)
        else:
            cy = float("nan")
            fy = self._yaw_feet if self.filter.prev is None else float(
                wrap_scalar(self.filter.prev + st.dyaw)
            )
            self.filter.prev2, self.filter.prev = self.filter.prev, fy
        slide = 0.0
        if self.roll is not None and frame.inclinometer is not None:
            slide = self.roll.update(contact, float(frame.inclinometer[0]))
        return DeadReckoningStep(st.dx_b, st.dy_b + slide, st.dyaw, cy, fy, slide, st.lifts,
                                 st.feet, st.blind_s)


class DeadReckoningLocalizer:
    """dr1 (``use_roll_method=False``) or dr2 (True): increments from the feet (plus the roll
    method's slides), heading from the filtered compass (eq. 6.2 with 6.3)."""

    def __init__(self, robot: SILO6, config: DeadReckoningConfig | None = None) -> None:
        self.config = config or DeadReckoningConfig()
        self.config.validate()
        self.kind = "dr2" if self.config.use_roll_method else "dr1"
        self.front = DeadReckoningFrontEnd(robot, self.config)
        self.x, self.y, self.yaw = self.config.x0, self.config.y0, self.config.yaw0
        self.P = np.diag([0.0, 0.0, self.config.heading_var_rad2])

    def update(self, frame: SensorFrame) -> PoseEstimate:
        """Advance by one frame."""
        st = self.front.step(frame)
        yaw = st.filtered_yaw
        # The increment happened between the two headings: rotate it by their mean.
        mid = self.yaw + 0.5 * wrap_scalar(yaw - self.yaw)
        self.x, self.y = compose(self.x, self.y, mid, st.dx_b, st.dy_b)
        c, s = np.cos(mid), np.sin(mid)
        F = np.array(
            [[1, 0, -s * st.dx_b - c * st.dy_b], [0, 1, c * st.dx_b - s * st.dy_b], [0, 0, 0]]
        )
        Q = world_covariance(
            self.config.noise.body_covariance(st.dx_b, st.dy_b, st.dyaw_feet, st.lifts,
                                              st.blind_s), mid
        )
        Q[2, 2] = self.config.heading_var_rad2  # the heading is measured, not integrated
        self.P = F @ self.P @ F.T + Q
        self.yaw = yaw
        return PoseEstimate(
            frame.t, self.x, self.y, self.yaw, self.P.copy(), sigma_xy=sigma_xy(self.P),
            support_feet=st.feet, protection_level_m=protection_level(self.P[:2, :2], 1e-3),
            alert_limit_m=ALERT_LIMIT_M,
        )
