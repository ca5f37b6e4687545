"""The robot's detection step, once per control tick: sweep, alarms, swept ground, speed gate.

Shared by the headless runner (``sim.run``) and the robot server (``robot_server.runtime``);
the hardware half is the port's (``robot_server.port.ScanningPort``)::

    det = pipeline.step(frame, estimate, command, dt, fix_quality, hdop, record=outbox)
    <gait on det.command>                                          # the gated command
    port.command(q); port.command_arm(det.arm_t, det.arm_head_body)
    port.step(dt)
    # det.alarms were recorded (outbox) and are published; det.event → an ``event``

(``robot_server.loop.RobotLoop`` runs it.) Each step first processes the readings of the
previous period (``frame.extras["detector"]``, ``DetectorSamples``, for the head path
commanded then): closed clusters become alarms (``record``: the outbox gives their ids),
forbidden zones and swept ground go into the gait's terrain map at once
(``ScanningUnit.process``).
Then it lays the head path of the coming period from the estimated pose and gates the gait
command with ``scanning.sweep_lead`` (SPEC §5: the sweep must stay ahead of the feet): zero
speed and yaw rate when the sweep cannot keep ahead, V and ω scaled by the speed factor when it
only slows the body.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from protocol.messages import Alarm, ForbiddenZone
from robot_server.alarms import AlarmParams
from robot_server.gait.types import GaitCommand
from robot_server.model import SILO6
from robot_server.planning.footprint import Footprint
from robot_server.port import BodyPose, DetectorSamples, SensorFrame
from robot_server.scanning import (
    ArmGeometry,
    RecordAlarm,
    ScanningUnit,
    ScanResult,
    SweepLead,
    SweepParams,
    SweepTick,
    SweptGround,
    head_world_covariance,
    sweep_lead,
    walks_on_swept_ground,
)


@dataclass(frozen=True)
class DetectionTick:
    """One detection step.

    - ``command``: the gait command after the sweep-lead gate; ``gate`` its ``SweepLead``;
      ``lead_m`` [m] the swept lead ahead of the feet (−inf before the first pass closes).
    - ``arm_t`` (K,) [s], ``arm_head_body`` (K, 3) [m, body frame]: the head path to send
      with ``ScanningPort.command_arm`` for the coming period; ``arm_q`` (K, 5) [rad] its
      joint targets (for a driver that takes joint angles).
    - ``alarms``: alarms recorded this tick (publish them; None where the outbox refused:
      the recorder holds them); ``zones``: provisional forbidden zones added to the terrain
      map this tick; ``swept`` (M, 2) [m, world] polygons of ground swept this tick.
    - ``samples``: detector samples processed this tick (0 when the frame had none matching
      the previous head path); ``event``: a sentence when the gate's state changed
      (``"slowing: …"``, ``"stopped: …"``, ``"sweep ahead: full speed"``), else None.
    """

    command: GaitCommand
    gate: SweepLead
    lead_m: float
    arm_t: np.ndarray
    arm_head_body: np.ndarray
    arm_q: np.ndarray
    alarms: tuple[Alarm | None, ...] = ()
    zones: tuple[ForbiddenZone, ...] = ()
    samples: int = 0
    event: str | None = None
    swept: tuple[np.ndarray, ...] = ()


class DetectionPipeline:
    """The robot half of detection for one robot (no I/O).

    ``robot`` geometry (footprint for the lead); ``terrain`` the gait's terrain map, built with
    ``require_swept=True``. ``sweep``, ``arm``, ``alarm`` parameters (defaults:
    ``SweepParams``, ``ArmGeometry``, ``AlarmParams``).
    """

    def __init__(self, robot: SILO6, terrain: SweptGround | None, *,
                 sweep: SweepParams | None = None, arm: ArmGeometry | None = None,
                 alarm: AlarmParams | None = None) -> None:
        self.robot = robot
        self.unit = ScanningUnit(sweep=sweep, arm=arm, alarm=alarm, terrain=terrain)
        self._pending: tuple[SweepTick, np.ndarray] | None = None
        self._gate_state = ""
        self.dropped_ticks = 0
        """Head paths whose readings never came back (their ground stays unswept)."""

    @property
    def sweep_params(self) -> SweepParams:
        return self.unit.arm_sweep.params

    def start(self, pose: BodyPose) -> np.ndarray:
        """Mark the start footprint at ``pose`` as swept (``ScanningUnit.mark_start``);
        returns its polygon (4, 2) [m, world]."""
        return self.unit.mark_start(pose, self.robot)

    def step(self, frame: SensorFrame, estimate: object, command: GaitCommand, dt: float,
             fix_quality: int = 0, hdop: float | None = None,
             record: RecordAlarm | None = None, walk_m: float | None = None) -> DetectionTick:
        """Process the frame's readings, lay the next head path, gate ``command``.

        ``estimate`` has ``x``, ``y`` [m], ``yaw`` [rad] and ``P`` (≥ 3 × 3, [m², rad²]) (a
        ``PoseEstimate``); roll and pitch come from the frame's inclinometer (level when
        absent); ``fix_quality``/``hdop`` the DGPS's now (copied into alarms); ``record``
        turns located objects into alarms (the outbox); ``walk_m`` [m] how far ``command``
        takes the body (the rest of a mission's segment; None: open-ended): the gate lets a
        motion over swept ground go without the arm leading when the ground it needs over
        min(0.3 m, ``walk_m`` + 0.05 m) is swept (a back-off to a segment's end near the
        field's edge needs no more)."""
        result = ScanResult()
        n = 0
        samples = frame.extras.get("detector")
        if self._pending is not None:
            tick, cov = self._pending
            self._pending = None
            if not len(tick.t):  # the arm idled: only the clock advances (clusters close)
                result = self.unit.process(tick, np.zeros(0), cov, fix_quality, hdop,
                                           record=record)
            elif isinstance(samples, DetectorSamples) and _same_path(tick, samples):
                result = self.unit.process(tick, np.asarray(samples.signal, float), cov,
                                           fix_quality, hdop,
                                           np.asarray(samples.head_height, float),
                                           record=record)
                n = len(samples.t)
            else:
                self.dropped_ticks += 1
        roll, pitch = frame.inclinometer if frame.inclinometer is not None else (0.0, 0.0)
        pose = BodyPose(float(estimate.x), float(estimate.y), 0.0, float(roll), float(pitch),
                        float(estimate.yaw))
        P = np.asarray(estimate.P, float)[:3, :3]
        if self.unit.terrain is not None:
            self.unit.terrain.swept_margin = self.swept_margin(P, pose.yaw)
        tick = self.unit.sweep(frame.t, dt, pose)
        self._pending = (tick, P)
        lead = self.unit.arm_sweep.lead_m(pose, self.robot)
        gate = sweep_lead(command, lead, self.sweep_params, self.robot)
        if (not gate.ok or gate.speed_factor < 1.0) and self.unit.terrain is not None \
                and walks_on_swept_ground(
                    command, pose, self.robot, self.unit.terrain.swept,
                    distance_m=0.3 if walk_m is None else min(0.3, max(walk_m, 0.0) + 0.05),
                    spin_radius_m=SPIN_DISC_M):
            # Ground swept already (the robot's own track, a lane beside it): nothing to
            # wait for — the foothold search keeps every foot on swept ground anyway.
            gate = SweepLead(True, 1.0, "")
        if not gate.ok:
            gated = dataclasses.replace(command, speed=0.0, yaw_rate=0.0)
            state = "stopped"
        elif gate.speed_factor < 1.0:
            gated = dataclasses.replace(command, speed=command.speed * gate.speed_factor,
                                        yaw_rate=command.yaw_rate * gate.speed_factor)
            state = "slowing"
        else:
            gated, state = command, "ok"
        event = None
        if state != self._gate_state:
            if state != "ok":
                event = f"{state}: {gate.reason}"
            elif self._gate_state:
                event = "sweep ahead: full speed"
            self._gate_state = state
        return DetectionTick(gated, gate, float(lead), tick.t, tick.head_body, tick.q,
                             result.alarms, result.merge.zones, n, event, result.swept)

    def swept_margin(self, P: np.ndarray, yaw: float) -> float:
        """[m] the swept ground a foot needs around it with the pose covariance ``P`` (3 × 3,
        [m², rad²]) at yaw ``yaw`` [rad]: ``SweepParams.swept_margin_m`` plus
        ``swept_margin_sigmas`` times the largest σ of the head's world position at either
        far corner of a pass (``head_world_covariance``), at most ``MAX_SWEPT_MARGIN_M``."""
        p = self.sweep_params
        arm = self.unit.merger.params.arm_sigma_m
        var = max(float(np.linalg.eigvalsh(head_world_covariance(
            P, yaw, np.array([p.line_x_max_m, side * p.half_width_m]), arm))[-1])
            for side in (1.0, -1.0))  # a position–yaw correlation favours one corner
        margin = p.swept_margin_m + p.swept_margin_sigmas * math.sqrt(max(var, 0.0))
        # A pose this uncertain has no swept ground to stand on (the gait then stops: no
        # foothold); the cap keeps the probes of ``swept_around`` bounded, NaN included.
        return min(margin, self.MAX_SWEPT_MARGIN_M) if math.isfinite(margin) \
            else self.MAX_SWEPT_MARGIN_M

    MAX_SWEPT_MARGIN_M = 0.2
    """[m] the largest swept margin ``swept_margin`` gives (also for a covariance with NaN)."""

    def flush(self, record: RecordAlarm | None = None) -> ScanResult:
        """Close every open cluster (end of the mission); zones go into the terrain map."""
        return self.unit.flush(record)


SPIN_DISC_M = Footprint.silo6().spin_disc_m
"""[m] a turn in place needs this disc swept, no more (``planning.footprint``: 0.57 m); on it
the arm need not lead and the body turns at the tracker's rate."""


def _same_path(tick: SweepTick, samples: DetectorSamples) -> bool:
    t = np.asarray(samples.t, float).reshape(-1)
    return len(t) == len(tick.t) and bool(np.allclose(t, tick.t, rtol=0.0, atol=1e-9))
