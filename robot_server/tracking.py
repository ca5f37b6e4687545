"""The chapter-7 path tracker: crab angle, yaw rate and speed that keep the body on the path.

SPEC §4 (thesis 7.3) with erratum 9 fixed. For segment S^i = P^i → P^{i+1}, heading ψ_i
(eq. 7.1), body centre (CoG) at p and body yaw φ:

- azimuth (7.2–7.4, corrected): ε_φ = wrap(φ − φ_D), φ_D = ψ_i, ω_CG = −Kp_φ ε_φ. The thesis's
  ω = +Kp_φ ε_φ drives the error up.
- lateral (7.5–7.6, corrected): e = (u × v)_z / |u| with u = P^{i+1} − P^i, v = p − P^i is the
  signed distance to the segment, > 0 when the CoG is *left* of it. The body moves in the world
  direction φ + α (α counter-clockwise in the body frame, ``GaitCommand``), so its lateral
  velocity is ė = V sin(φ + α − ψ_i) = V sin(ε_φ + α). To move toward the segment we need
  sin(ε_φ + α) of the sign of −e: the approach angle is β = −sat(Kp_α e, α_max) and the crab
  angle α = β − ε_φ (the heading error is compensated so the crab always closes the gap; with
  ε_φ = 0 this is the thesis's law with σ = −sign(q) instead of +sign(q)). Then
  ė = −V sin(Kp_α e) ≈ −V Kp_α e: the gap decays over 1/Kp_α = 0.2 m of travel.
- speed (7.7): V_CH = V_CHN while |ε_φ| < ε_φmax, else 0 (and the body spins back).
- switching (7.8–7.9, corrected): go to S^{i+1} once u · (p − P^{i+1}) ≥ 0, i.e. the CoG has
  passed the perpendicular through P^{i+1} (the thesis's w = P^{i+1} − CoG switches at once).
- gait selection (7.3.4): spin in place at each segment start until |ε_φ| < ε_spin, then crab.

Beyond the thesis, ``connector_mode="crab"``: on short transit connectors the robot does not
spin to face the connector; it walks along it at whatever crab angle that needs (the gait is
omnidirectional) while turning toward the next swath's heading, so the turn overlaps the walk.

Safety: while the localization budget is exceeded the tracker commands zero speed and zero yaw
rate with ``stop_reason = "localization_budget_exceeded"`` and resumes when it is back.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Literal

from msgspec import Meta

from robot_server import config
from robot_server.gait.types import GaitCommand, GaitMode
from robot_server.planning.path import CoveragePath, Segment, SegmentKind

STOP_LOCALIZATION = "localization_budget_exceeded"
STOP_DONE = "path_complete"


def wrap_angle(a: float) -> float:
    """a [rad] wrapped to [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def lateral_offset(p: tuple[float, float], seg: Segment) -> float:
    """Signed distance [m] from p to the line of ``seg``, > 0 left of it (eq. 7.6: q / |u|)."""
    ux, uy = seg.end[0] - seg.start[0], seg.end[1] - seg.start[1]
    vx, vy = p[0] - seg.start[0], p[1] - seg.start[1]
    return (ux * vy - uy * vx) / math.hypot(ux, uy)


def passed_end(p: tuple[float, float], seg: Segment) -> bool:
    """True once p has reached the perpendicular through seg.end: u · (p − P^{i+1}) ≥ 0
    (eq. 7.8 with the corrected w of erratum 9)."""
    ux, uy = seg.end[0] - seg.start[0], seg.end[1] - seg.start[1]
    return ux * (p[0] - seg.end[0]) + uy * (p[1] - seg.end[1]) >= 0.0


_HALF_PI = math.pi / 2 + 1e-12  # [rad] the limit with a rounding tolerance


@dataclass(frozen=True)
class TrackingParams:
    """Tracking controller parameters (thesis 7.4 gains as defaults).

    - ``speed`` V_CHN [m/s] (> 0): nominal sweeping speed; SILO6 0.050.
    - ``kp_heading`` Kp_φ [1/s] (> 0): azimuth gain; thesis 0.2.
    - ``kp_lateral`` Kp_α [rad/m] (> 0): crab-angle gain; thesis 0.005 rad/mm = 5 rad/m.
    - ``crab_max`` α_max [rad] in (0, π/2]: crab-angle saturation; thesis π/2.
    - ``heading_gate`` ε_φmax [rad] (> 0): speed is 0 at or above this heading error; 5°.
    - ``spin_exit`` [rad] (> 0, ≤ heading_gate): spinning at a segment start ends below it.
    - ``max_yaw_rate`` [rad/s] (> 0): yaw-rate limit; support feet at 0.05 m/s about 0.6 m
      from the centre allow ≈ 0.08 rad/s.
    - ``compensate_heading``: crab angle α = β − ε_φ (erratum 9) instead of the thesis's α = β.
    - ``connector_mode`` "spin" (thesis: spin, walk forward, spin) or "crab" (walk the
      connector sideways while turning toward the next swath).
    - ``connector_turn``: with "crab", turn toward the next swath while walking the
      connector (True) or keep the heading and spin at the next swath's start (False).
    - ``crab_connector_max_m`` [m] (> 0): transits longer than this always use "spin".
    - ``recovery_enter_m`` [m] (>= 0; 0 = off, the thesis's law): beyond the thesis, when a
      spin at a segment start ends with |e| above this (the spinning gait does not turn
      exactly about the CoG: up to ~30 mm on the EXP-4 replica), the body first walks to the
      line at the approach angle ``recovery_approach`` (the gait is omnidirectional) instead
      of closing the gap along the swath at ė = −V sin(Kp_α e) (5 mm/s at 0.02 m).
    - ``recovery_exit_m`` [m] (> 0, < ``recovery_enter_m``): that walk ends below it and the
      crab law (7.5) takes over.
    - ``recovery_approach`` [rad] in (0, π/2]: |β| of that walk; π/2 walks straight sideways
      (no advance along the swath, so not sweeping time), less also advances (sweeping).
    - ``own_recoveries`` (>= 0): beyond the thesis, the ways on a stuck robot tries by itself
      from one place (a detour, a re-plan, backing out, giving up ground:
      ``missions.TrackedMission.recover``) before it waits for its operator; 0: it waits at
      once (an operator who wants to decide each time, or a test of the ways out).
    - ``out_of_ways``: when those ways are spent (or none is left to try) at one place,
      ``"end"``: a coverage mission ends, the rest of its field left unswept as remnants and
      the robot standing where it is (the issue's "never waits forever": an unattended
      survey ends with its report); ``"wait"``: it waits for its operator. With
      ``own_recoveries`` 0, and for a path mission, the robot always waits.
    """

    speed: Annotated[float, Meta(gt=0.0, description=
                     "V_CHN, nominal sweeping speed [m/s]")] = 0.05
    kp_heading: Annotated[float, Meta(gt=0.0, description="Kp_φ, azimuth gain [1/s]")] = 0.2
    kp_lateral: Annotated[float, Meta(gt=0.0, description=
                          "Kp_α, crab-angle gain [rad/m]")] = 5.0
    crab_max: Annotated[float, Meta(gt=0.0, le=_HALF_PI, description=
                        "α_max, crab-angle saturation [rad]")] = math.pi / 2
    heading_gate: Annotated[float, Meta(gt=0.0, description=
                            "ε_φmax, speed 0 at or above this heading error [rad]")] = \
        math.radians(5.0)
    spin_exit: Annotated[float, Meta(gt=0.0, description=
                         "spinning at a segment start ends below it, <= heading_gate "
                         "[rad]")] = math.radians(5.0)
    max_yaw_rate: Annotated[float, Meta(gt=0.0, description="yaw-rate limit [rad/s]")] = 0.08
    compensate_heading: Annotated[bool, Meta(description=
                                  "α = β − ε_φ (erratum 9) instead of α = β")] = True
    connector_mode: Annotated[Literal["spin", "crab"], Meta(description=
                              "spin, walk, spin (thesis) or walk the connector sideways")] = \
        "spin"
    connector_turn: Annotated[bool, Meta(description=
                              "with crab: turn toward the next swath while walking")] = True
    crab_connector_max_m: Annotated[float, Meta(gt=0.0, description=
                                    "transits longer than this always spin [m]")] = 2.0
    recovery_enter_m: Annotated[float, Meta(ge=0.0, description=
                                "walk to the line first when |e| exceeds it after a spin; "
                                "0 = off (thesis) [m]")] = 0.01
    recovery_exit_m: Annotated[float, Meta(description=
                               "that walk ends below it, in (0, recovery_enter_m) [m]")] = 0.003
    recovery_approach: Annotated[float, Meta(gt=0.0, le=_HALF_PI, description=
                                 "|β| of that walk [rad]")] = math.pi / 2
    own_recoveries: Annotated[int, Meta(ge=0, le=100, description=
                              "ways on a stuck robot tries from one place before it waits "
                              "for its operator; 0 = wait at once")] = 6
    out_of_ways: Annotated[Literal["end", "wait"], Meta(description=
                           "a coverage mission whose own ways on from one place are spent: "
                           "end, the rest of the field left as remnants, or wait for its "
                           "operator")] = "end"

    def validate(self) -> None:
        """Raise ValueError naming the first bad parameter (bounds: ``config.check``)."""
        config.check(self)
        config.check_finite(self, ("speed", "kp_heading", "kp_lateral", "heading_gate",
                                   "spin_exit", "max_yaw_rate", "crab_connector_max_m",
                                   "recovery_enter_m"))
        if self.recovery_enter_m > 0 and not 0 < self.recovery_exit_m < self.recovery_enter_m:
            raise ValueError(
                f"TrackingParams.recovery_exit_m: must be in (0, recovery_enter_m = "
                f"{self.recovery_enter_m}) m, got {self.recovery_exit_m!r}"
            )
        if self.spin_exit > self.heading_gate + 1e-12:
            raise ValueError(f"TrackingParams.spin_exit: must be <= heading_gate "
                             f"({self.heading_gate}), got {self.spin_exit}")


@dataclass(frozen=True)
class TrackingOutput:
    """One tick of the tracker.

    - ``command`` for the gait; ``segment`` index i of S^i being tracked (== len(path) when
      done); ``done`` the CoG passed the last end point.
    - ``lateral_error`` e [m] (> 0 left of the segment); ``heading_error`` ε_φ [rad].
    - ``sweeping`` on a SWEEP segment and walking along it (not spinning at its start).
    - ``stop_reason`` why the speed is forced to 0 beyond the control law (localization,
      path complete), else None.
    """

    command: GaitCommand
    segment: int
    done: bool
    lateral_error: float
    heading_error: float
    sweeping: bool
    stop_reason: str | None


class PathTracker:
    """Chapter-7 tracker over a ``CoveragePath`` (or bare points, all sweeping).

    ``step`` is called once per control tick with the *estimated* pose; it keeps only the
    segment index and the spin flag between ticks.
    """

    def __init__(
        self, path: CoveragePath | Sequence[tuple[float, float]], params: TrackingParams,
        hold_heading: float | None = None,
    ) -> None:
        """``hold_heading`` [rad]: the heading a path that starts by backing out (``DETOUR``
        legs before any sweep) holds, turned to in place first; None holds the heading the
        body has (``_connector_heading``)."""
        params.validate()
        if not isinstance(path, CoveragePath):
            path = CoveragePath.from_points(path)
        if len(path.segments) == 0:
            raise ValueError("path: no segments to track")
        self.path = path
        self.params = params
        self.segment = 0
        self._spinning: bool | None = None  # None = decide at the segment start
        self._recovering = False  # walking sideways to the line after a spin
        self._no_recovery = -1  # the segment on which the sideways walk was given up
        self.hold_heading = hold_heading
        self._unspin = hold_heading is not None  # turn to hold_heading before backing out

    @property
    def recovering(self) -> bool:
        """Walking sideways back to the line after a spin (``recovery_enter_m``)."""
        return self._recovering

    def give_up_recovery(self) -> None:
        """Close the gap on the current segment by the crab law (7.5) instead of the sideways
        walk: with the detector on, the sweep gate holds a walk sideways off the swept strip
        that the arm cannot sweep ahead of (a lane start by the field edge)."""
        self._recovering = False
        self._no_recovery = self.segment

    @property
    def done(self) -> bool:
        """True once the last segment's end has been passed."""
        return self.segment >= len(self.path.segments)

    def _is_crab_connector(self, i: int) -> bool:
        s = self.path.segments[i]
        if s.kind is SegmentKind.DETOUR:
            return True  # a detour never spins: it walks around zones at a crab angle
        return (
            self.params.connector_mode == "crab"
            and s.kind is SegmentKind.TRANSIT
            and s.length <= self.params.crab_connector_max_m
            and i > 0
        )

    def _connector_heading(self, i: int, yaw: float) -> float:
        """φ_D on a crab connector: the heading of the next sweep segment (turn while walking),
        or, without ``connector_turn``, the heading of the segment before the connector. A
        detour holds the heading of the swath it serves (the last sweep segment before it):
        it never turns near the zones it avoids."""
        segs = self.path.segments
        if segs[i].kind is SegmentKind.DETOUR:
            for s in reversed(segs[:i]):
                if s.kind is SegmentKind.SWEEP:
                    return s.heading
            # A plan that starts by backing out (``TrackedMission._retreat``) has no swath
            # before it: hold the heading it has. Taking the next lane's made a stuck robot
            # turn at the yaw-rate limit while it backed out between the zones, and no
            # foothold fitted that motion (the 10 m survey, seed 0: stuck for good).
            return yaw if self.hold_heading is None else self.hold_heading
        if not self.params.connector_turn:
            return segs[i - 1].heading
        for s in segs[i + 1 :]:
            if s.kind is SegmentKind.SWEEP:
                return s.heading
        return yaw

    def _yaw_rate(self, eps: float, dt: float) -> float:
        p = self.params
        w = -p.kp_heading * eps  # eq. 7.3 with the sign of erratum 9
        w = max(-p.max_yaw_rate, min(p.max_yaw_rate, w))
        if abs(w) * dt > abs(eps):  # do not overshoot within one tick
            w = -eps / dt
        return w

    def step(
        self, x: float, y: float, yaw: float, dt: float, *, budget_exceeded: bool = False
    ) -> TrackingOutput:
        """Commands for the CoG at (x, y) [m], yaw [rad] (world frame, estimated), tick ``dt``
        [s]. ``budget_exceeded``: the localization uncertainty is above its budget → stop."""
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise ValueError(f"pose: non-finite (x, y, yaw) = ({x}, {y}, {yaw})")
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt: must be > 0 s, got {dt}")
        p = self.params
        segs = self.path.segments
        pos = (x, y)

        if budget_exceeded:
            # The estimate cannot be trusted: neither move nor switch segments on it.
            i = min(self.segment, len(segs) - 1)
            return TrackingOutput(
                GaitCommand(0.0, 0.0, 0.0, GaitMode.CRAB), self.segment, self.done,
                lateral_offset(pos, segs[i]), wrap_angle(yaw - segs[i].heading), False,
                STOP_LOCALIZATION,
            )

        while self.segment < len(segs) and passed_end(pos, segs[self.segment]):
            self.segment += 1
            self._spinning = None
            self._recovering = False
        if self.done:
            last = segs[-1]
            return TrackingOutput(
                GaitCommand(0.0, 0.0, 0.0, GaitMode.CRAB), self.segment, True,
                lateral_offset(pos, last), wrap_angle(yaw - last.heading), False, STOP_DONE,
            )

        i = self.segment
        seg = segs[i]
        e = lateral_offset(pos, seg)
        beta = -max(-p.crab_max, min(p.crab_max, p.kp_lateral * e))  # approach angle (7.5)

        if self._is_crab_connector(i):
            eps = wrap_angle(yaw - self._connector_heading(i, yaw))
            if self._unspin and seg.kind is SegmentKind.DETOUR and abs(eps) >= p.spin_exit:
                # Stuck part-way through a spin, turn back the way it came in place (its feet
                # retrace footholds they had) before backing out: walking back turned, or
                # turning while walking, found no foothold beside a zone (the L 8 m × 6 m
                # survey, seed 1, MuJoCo: stuck for good 34° into a lane-end spin).
                return TrackingOutput(GaitCommand(0.0, 0.0, self._yaw_rate(eps, dt),
                                                  GaitMode.SPIN), i, False, e, eps, False, None)
            self._unspin = False
            alpha = wrap_angle(seg.heading + beta - yaw)  # walk along the connector as it is
            cmd = GaitCommand(alpha, p.speed, self._yaw_rate(eps, dt), GaitMode.CRAB)
            return TrackingOutput(cmd, i, False, e, eps, False, None)

        eps = wrap_angle(yaw - seg.heading)  # eq. 7.4
        if self._spinning is None:
            self._spinning = abs(eps) >= p.spin_exit
        elif self._spinning and abs(eps) < p.spin_exit:
            self._spinning = False
            self._recovering = 0 < p.recovery_enter_m < abs(e) and self._no_recovery != i
        elif not self._spinning and abs(eps) >= p.heading_gate:
            self._spinning = True  # eq. 7.7 stops the body; turn back in place
        w = self._yaw_rate(eps, dt)
        if self._spinning:
            return TrackingOutput(
                GaitCommand(0.0, 0.0, w, GaitMode.SPIN), i, False, e, eps, False, None
            )
        if self._recovering and abs(e) < p.recovery_exit_m:
            self._recovering = False
        if self._recovering:
            # Straight sideways to the line at the nominal speed: the gap closes at V instead
            # of V sin(Kp_α e) (≈ 5 mm/s at 0.02 m with the thesis gain), and the body does
            # not advance along the swath meanwhile, so this is not sweeping time.
            alpha = wrap_angle(-math.copysign(p.recovery_approach, e) - eps)
            advancing = p.recovery_approach < math.pi / 2 - 1e-9
            speed = min(p.speed, abs(e) / dt / math.sin(p.recovery_approach))
            cmd = GaitCommand(alpha, speed, w, GaitMode.CRAB)
            return TrackingOutput(
                cmd, i, False, e, eps, advancing and seg.kind is SegmentKind.SWEEP, None
            )
        alpha = beta - eps if p.compensate_heading else beta
        alpha = max(-p.crab_max, min(p.crab_max, alpha))
        cmd = GaitCommand(alpha, p.speed, w, GaitMode.CRAB)
        return TrackingOutput(cmd, i, False, e, eps, seg.kind is SegmentKind.SWEEP, None)
