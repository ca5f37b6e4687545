"""The messages of the DYLEMA wire protocol (DESIGN "Zenoh key space", contract).

Every message is a ``msgspec.Struct`` encoded as JSON by ``protocol.codec`` (so a station in
any language can read it) and carries ``schema`` (the protocol version, ``SCHEMA_VERSION``).
Units are SI (m, s, rad); positions are local east/north/up metres from the field datum and
yaw is counter-clockwise from east. Requests (station → robot) refuse unknown fields so that a
misspelt field is reported instead of silently ignored; robot → station messages accept
unknown fields so that older stations can read newer robots.

RPC replies all derive from ``Reply``: ``{ok, error: {code, message}}`` plus the verb's
fields. Error codes are listed in ``ErrorCode``.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec

SCHEMA_VERSION = 1
"""Version of this protocol; bumped on any incompatible change."""

MAX_SPEED_MPS = 0.1
"""Highest body speed a request may ask [m/s] (SPEC: both margins reach 0 above ~0.08 m/s)."""
MAX_YAW_RATE = 0.5
"""Highest yaw rate a request may ask [rad/s]."""
MAX_PATH_POINTS = 20_000
"""Most points of a path mission (≈ 0.8 MB of JSON, within ``limits.MAX_REQUEST_BYTES``)."""
MAX_POLYGON_VERTICES = 10_000
"""Most vertices of a field or obstacle polygon."""
MAX_OBSTACLES = 200
"""Most obstacle polygons of a coverage mission."""

Schema = Annotated[int, msgspec.Meta(ge=1, le=1_000_000, description="protocol version")]
Finite = Annotated[float, msgspec.Meta(ge=-1e9, le=1e9)]
"""A finite coordinate [m] (JSON has no NaN; this also refuses ±1e999)."""
Angle = Annotated[float, msgspec.Meta(ge=-math.pi, le=math.pi)]
Speed = Annotated[float, msgspec.Meta(ge=0.0, le=MAX_SPEED_MPS)]
YawRate = Annotated[float, msgspec.Meta(ge=-MAX_YAW_RATE, le=MAX_YAW_RATE)]
Ident = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_-]{1,64}$")]
Seq = Annotated[int, msgspec.Meta(ge=0, le=2**53)]
Epoch = Annotated[int, msgspec.Meta(ge=0, le=2**53)]
OutboxEpoch = Annotated[str, msgspec.Meta(pattern=r"^[A-Za-z0-9_]{0,32}$")]
"""A robot's alarm-outbox epoch: a short token drawn when the outbox file is created ("" for
outboxes from before epochs); part of every alarm id."""
"""A session or outbox epoch: an integer chosen once per station session / per outbox file, so
that sequence numbers restarting at 1 never collide with an earlier run's."""
Stamp = Annotated[float, msgspec.Meta(ge=0.0, le=1e11)]
"""A source timestamp: the sender's wall clock (Unix time [s], ``time.time()``)."""
GaitModeName = Literal["crab", "circular", "spin"]
LocalizationName = Literal["ekf", "dr1", "dr2", "odometry", "truth"]
Point2 = tuple[Finite, Finite]


def _check_schema(schema: int) -> None:
    if schema > SCHEMA_VERSION:
        raise ValueError(
            f"schema: unsupported protocol version {schema} (this side speaks {SCHEMA_VERSION})"
        )


class _Request(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Base of every station → robot message."""

    schema: Schema = SCHEMA_VERSION
    station: Ident | None = None
    """Id of the station sending the request (for the log and the link-loss policy)."""
    stamp: Stamp | None = None
    """Source timestamp: the station's wall clock (Unix time [s]) when it sent the request;
    the robot uses it for freshness (``robot_server.command_gate``). None from older
    stations."""

    def __post_init__(self) -> None:
        _check_schema(self.schema)


class _Message(msgspec.Struct, kw_only=True):
    """Base of every robot → station message."""

    schema: Schema = SCHEMA_VERSION
    stamp: float | None = None
    """Source timestamp: the robot's wall clock (Unix time [s]) when the message was made, so
    that a station tells stale telemetry from fresh (``operator_ui.link.Staleness``). None
    from older robots."""

    def __post_init__(self) -> None:
        _check_schema(self.schema)


# --------------------------------------------------------------------------------------------
# Telemetry
# --------------------------------------------------------------------------------------------


class Pose(msgspec.Struct, kw_only=True):
    """Body pose, world frame: x, y, z [m]; roll, pitch, yaw [rad] (ZYX, yaw from east)."""

    x: float
    y: float
    z: float = 0.0
    roll: float = 0.0
    pitch: float = 0.0
    yaw: float = 0.0


class LegState(msgspec.Struct, kw_only=True):
    """One leg: ``name`` (FL FR ML MR RL RR), ``phase`` (support/lift/move/descend/wait),
    ``support`` (carrying the body), ``foot`` world point [m] (estimated), ``joints`` [rad]."""

    name: str
    phase: str
    support: bool
    foot: tuple[float, float, float]
    joints: tuple[float, float, float]


class MissionProgress(msgspec.Struct, kw_only=True):
    """Where the mission stands: ``segment`` index of ``segments``, ``progress`` in [0, 1]
    (fraction of the path length covered: the segments passed plus the projection of the
    pose on the current one), ``done``; ``eta_s`` [s] time left (remaining length at the
    commanded speed plus the spins still ahead; None from robots older than this field)."""

    mission_id: str
    kind: Literal["path", "coverage", "open_loop"]
    segment: int
    segments: int
    progress: float
    done: bool = False
    eta_s: float | None = None


SAFETY_STATES: tuple[str, ...] = ("idle", "teleop", "mission", "paused", "stopped", "stuck",
                                   "estopped")
"""Values of ``SafetyInfo.state`` (``robot_server.safety.SafetyState``)."""
SAFETY_REASONS: tuple[str, ...] = (
    "none", "operator", "teleop_deadman", "station_link_lost", "localization_budget_exceeded",
    "stability_margin_at_floor", "no_valid_foothold", "estop_station", "estop_local", "fault",
    "mission_done", "mission_aborted", "sweep_blocked", "localization_integrity",
    "no_progress",
)
"""Values of ``SafetyInfo.reason`` (``robot_server.safety.Reason``)."""


class SafetyInfo(msgspec.Struct, kw_only=True):
    """The safety state machine: ``state`` one of ``SAFETY_STATES`` (idle, teleop, mission,
    paused, stopped, stuck, estopped); ``reason`` why it is paused/stopped/stuck/estopped, one
    of ``SAFETY_REASONS`` ("none" otherwise); ``since`` [s] uptime (wall clock) it entered the
    state; ``tick`` control tick it entered the state; ``detail`` free text. While ``stuck``:
    ``position`` (x, y) [m] where; ``blocking_zones`` the forbidden zones around the feet, as
    the alarm ids they were declared around (a zone of another source by its ``source`` and
    centre, e.g. ``known@3.20,2.40``), so the station can offer to release one by marking
    its alarm false (``zone.release``); ``ways_out`` what the operator can do
    (``zone.release``, ``mission.replan``, ``teleop``)."""

    state: str
    reason: str = "none"
    since: float = 0.0
    tick: int = 0
    detail: str = ""
    link_policy: str = "pause"
    stations: int = 0
    position: tuple[float, float] | None = None
    blocking_zones: list[str] = []
    ways_out: list[str] = []


FiniteOrNone = Finite | None
"""A finite value, or None where the robot has none (JSON has no NaN: a non-finite
estimate is sent as None, ``robot_server.server.telemetry.finite_or_none``)."""
AlarmText = Annotated[str, msgspec.Meta(max_length=1000)]


class Integrity(msgspec.Struct, kw_only=True):
    """The position integrity of the estimate the robot trusts (issue 14; the
    ``PoseEstimate`` of its EKF, dead reckoning or odometry, docs/localization.md
    "Integrity"). None values: not computed (no DGPS fix yet, or an estimator without one).

    - ``protection_level_m`` PL [m], a bound on the horizontal position error at the
      estimator's integrity risk; ``alert_limit_m`` AL [m] the limit the safety machine
      compares it with (PL > AL stops a mission as ``localization_integrity``).
    - ``integrity_alarm`` why the estimate cannot be trusted (persistent DGPS ↔ dead
      reckoning disagreement, inconsistent innovations), None when it can.
    - ``innovation`` (dx, dy) [m] and ``innovation_cov`` (S_xx, S_xy, S_yy) [m²] of the last
      DGPS fix processed; ``mahalanobis2`` its d² [-]; ``nis_window`` the mean normalised
      innovation squared of the recent accepted fixes (1 when consistent).
    - ``rejected_fixes`` fixes refused so far (gate, quality or parse), ``gated_fixes`` of
      them by the Mahalanobis gate, ``consecutive_rejections`` gated in a row now,
      ``accepted_fixes``.
    - ``refix_supported`` the estimator can re-fix onto the DGPS (the EKF; dead reckoning
      and odometry publish PL and AL but use no fix); ``refix_pending`` an operator accepted
      a re-fix (``localization.accept_refix``) that the next fix will apply; ``refixes``
      re-fixes applied so far."""

    protection_level_m: FiniteOrNone = None
    alert_limit_m: FiniteOrNone = None
    integrity_alarm: AlarmText | None = None
    innovation: tuple[FiniteOrNone, FiniteOrNone] | None = None
    innovation_cov: tuple[FiniteOrNone, FiniteOrNone, FiniteOrNone] | None = None
    mahalanobis2: FiniteOrNone = None
    nis_window: FiniteOrNone = None
    rejected_fixes: Seq = 0
    gated_fixes: Seq = 0
    consecutive_rejections: Seq = 0
    accepted_fixes: Seq = 0
    refix_supported: bool = False
    refix_pending: bool = False
    refixes: Seq = 0


class RobotState(_Message, kw_only=True):
    """Telemetry of one robot (key ``dylema/robot/<rid>/state``).

    - ``t`` [s] robot clock, ``tick`` control tick count, ``seq`` message counter.
    - ``pose`` the estimate the controller trusts; ``cov`` (3×3 row-major, 9 floats) its
      covariance over (x [m], y [m], yaw [rad]); ``localization`` which estimator.
    - ``gait`` gait mode; ``crab_angle`` [rad]; ``speed`` [m/s]; ``yaw_rate`` [rad/s]: the
      command applied this tick; ``body_speed`` [m/s] the speed the gait actually applied.
    - ``stability_margin`` ME [m] (Def. 2.9); ``kinematic_margin`` C [m or rad] (eq. 3.17);
      ``stop_reason`` the gait's speed gate (``StopReason``).
    - ``legs`` six ``LegState``; ``fix_quality`` GGA fix quality (0 none … 4 RTK fixed),
      ``hdop`` (None without a fix); ``mission`` progress or None; ``safety``.
    - ``true_pose`` the simulator's truth (None on a real robot).
    - ``uptime`` [s] wall clock since the robot server started: the clock of the safety
      machine (``safety.since``) and of ``last_teleop_t``, the arrival of the last accepted
      teleop command (None if never).
    - ``instance`` a random id drawn when the robot server process starts: two servers
      publishing under one robot id show two instances on one key (a station flags it).
    - ``alarm_epoch`` / ``alarm_last_seq`` the robot's alarm outbox epoch and highest alarm
      seq: a station that holds fewer has lost the last alarm(s) and replays them at once,
      without waiting for the next alarm to reveal the gap.
    - ``teleop_owner`` the station holding the teleop control lease (None: nobody).
    - ``integrity`` the estimate's protection level against the alert limit, its alarm and
      the DGPS innovation statistics (``Integrity``; None when the robot trusts the
      simulator's truth, and from robots older than this field).
    """

    robot_id: str
    t: float
    tick: int
    seq: int
    pose: Pose
    cov: tuple[float, ...]
    localization: str
    gait: str
    crab_angle: float
    speed: float
    yaw_rate: float
    body_speed: float
    stability_margin: float
    kinematic_margin: float
    stop_reason: str
    legs: tuple[LegState, ...]
    fix_quality: int
    hdop: float | None
    mission: MissionProgress | None
    safety: SafetyInfo
    true_pose: Pose | None = None
    last_teleop_t: float | None = None
    uptime: float = 0.0
    instance: str | None = None
    alarm_epoch: OutboxEpoch | None = None
    alarm_last_seq: int | None = None
    teleop_owner: str | None = None
    integrity: Integrity | None = None


ZONE_SOURCES: tuple[str, ...] = ("known", "alarm", "touchdown_failed", "operator")
"""Values of ``ForbiddenZone.source``: given to the robot before it walks (``map.load``: a
survey, a known hazard), declared around a detector alarm (provisional while the alarm is
being located, then final with its ``alarm_id``), declared where a foot found no ground, or
added by an operator."""


class ForbiddenZone(msgspec.Struct, kw_only=True):
    """A disc the feet must not land in — the one forbidden-zone type of the system (the
    robot's terrain map stores these, the robot publishes them, the station draws them).

    Centre ``x``, ``y`` [m, local frame], ``radius`` [m] of the zone itself, the
    ``safety_radius`` [m] foot centres stay out of (thesis 3.11; ≥ ``radius``), ``source``
    one of ``ZONE_SOURCES``, ``id`` assigned by the robot's terrain map when the zone is
    added (unique per robot session; empty in a request), ``alarm_id`` the alarm a final alarm
    zone belongs to (None for provisional and non-alarm zones)."""

    x: Finite
    y: Finite
    radius: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)]
    safety_radius: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)]
    source: Literal["known", "alarm", "touchdown_failed", "operator"] = "known"
    id: str = ""
    alarm_id: str | None = None

    def __post_init__(self) -> None:
        if self.safety_radius < self.radius:
            raise ValueError(f"zone: safety_radius {self.safety_radius} < radius {self.radius}")


class ForbiddenZones(_Message, kw_only=True):
    """Every forbidden zone of the robot's terrain map (key ``dylema/robot/<rid>/zones``),
    the full list each time: ``seq`` counts the changes, ``t`` [s] robot clock."""

    robot_id: str
    t: float
    seq: int
    zones: list[ForbiddenZone] = []


class SweptArea(_Message, kw_only=True):
    """Ground the detector has swept (key ``dylema/robot/<rid>/swept``), incrementally: each
    message carries the polygons swept since the previous one (the detector head's real
    tracks grown by its footprint radius, eroded so that nothing unswept is included); the
    union of all messages of a mission is its swept area. ``seq`` counts the messages of this
    robot session (a gap means a lost increment: ask ``swept`` for the whole area), ``t`` [s]
    robot clock, ``polygons`` exterior rings [[x, y], …] [m, local frame]."""

    robot_id: str
    mission_id: str | None
    t: float
    seq: int
    polygons: list[list[Point2]] = []


class Remnant(msgspec.Struct, kw_only=True):
    """Ground of a mission's field the robot did not sweep: where a deminer must start by
    hand. ``polygon`` exterior ring [[x, y], …] [m, local frame]; ``area_m2`` [m²];
    ``reason`` in words ("not swept: blocked by alarm silo6-a1-7", "not swept: not
    reached"); ``zone_ids`` the forbidden zones beside it and ``alarm_ids`` their alarms."""

    polygon: list[Point2]
    area_m2: float
    reason: str
    zone_ids: list[str] = []
    alarm_ids: list[str] = []


class MissionReport(_Message, kw_only=True):
    """The end of a mission (key ``dylema/robot/<rid>/report``, reliable, once): what was
    swept and what was not. ``field_area_m2`` [m²] the field minus its no-go areas,
    ``swept_m2`` [m²] of it swept, ``duration_s`` [s] robot time from start to end,
    ``remnants`` the unswept pieces, ``stuck_events`` how often the robot got stuck,
    ``detours`` / ``replans`` its own ways out."""

    robot_id: str
    mission_id: str
    t: float
    end: Literal["complete", "aborted"] = "complete"
    field_area_m2: float = 0.0
    swept_m2: float = 0.0
    duration_s: float = 0.0
    remnants: list[Remnant] = []
    stuck_events: int = 0
    detours: int = 0
    replans: int = 0


class Datum(msgspec.Struct, kw_only=True):
    """The field datum: UTM zone ``epsg`` and the local origin ``easting``/``northing`` [m]."""

    epsg: Annotated[int, msgspec.Meta(ge=1024, le=999999)]
    easting: float
    northing: float


class Alarm(_Message, kw_only=True):
    """One detector alarm (key ``dylema/robot/<rid>/alarm/<id>``), as stored in the outbox.

    ``id`` = ``"<robot_id>-<epoch>-<seq>"``, assigned only by the robot's outbox: ``epoch``
    names the outbox file (random, made when the file is created; "" for outboxes from before
    epochs, whose ids are ``"<robot_id>-<seq>"``), ``seq`` increases by one per alarm of that
    outbox — a robot whose outbox file was lost starts a new epoch, so no id is ever reused;
    ``zone_radius_m``/``zone_safety_m`` [m] the forbidden disc the robot keeps around it
    (restored from the outbox after a restart);
    ``t`` [s] robot clock; ``x``, ``y`` [m] local frame (estimated position of the detector
    head), ``sigma_m`` [m] 1-σ position uncertainty; ``signal`` detector signal (normalised,
    ≥ 0); ``fix_quality``/``hdop`` of the DGPS at the time; ``datum`` to convert to UTM/WGS84.

    Optional (issue 15; older robots omit them, older stations ignore them): ``utc`` [s since
    1970-01-01 UTC] the alarm's time when the robot clock is synchronised, ``clock_source``
    what it is synchronised against (``gps``: GGA time; ``station``: the station heartbeat's
    ``utc``) and ``clock_offset_s`` = utc − t [s] (``robot_server.clock.RobotClock``);
    ``cov_xx``, ``cov_xy``, ``cov_yy`` [m²] the position covariance (the error ellipse;
    ``sigma_m`` = √λ_max of it).
    """

    id: str
    seq: Seq
    t: float
    robot_id: Ident
    mission_id: str | None
    x: Finite
    y: Finite
    sigma_m: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)]
    signal: Annotated[float, msgspec.Meta(ge=0.0, le=1e9)]
    fix_quality: Annotated[int, msgspec.Meta(ge=0, le=9)]
    hdop: float | None
    datum: Datum | None
    epoch: OutboxEpoch = ""
    zone_radius_m: float | None = None
    zone_safety_m: float | None = None
    utc: Annotated[float, msgspec.Meta(ge=0.0, le=1e10)] | None = None
    clock_source: Literal["gps", "station"] | None = None
    clock_offset_s: Annotated[float, msgspec.Meta(ge=-1e10, le=1e10)] | None = None
    cov_xx: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)] | None = None
    cov_xy: Annotated[float, msgspec.Meta(ge=-1e6, le=1e6)] | None = None
    cov_yy: Annotated[float, msgspec.Meta(ge=0.0, le=1e6)] | None = None


class Event(_Message, kw_only=True):
    """A human-readable event (key ``dylema/robot/<rid>/event``): ``code`` machine-readable
    (``dgps_lost``, ``stopped:localization``, ``mission_done``, …), ``text`` for the operator,
    ``level`` info/warning/error; ``seq`` per-robot counter; ``t`` [s] robot clock."""

    robot_id: str
    t: float
    seq: int
    level: Literal["info", "warning", "error"]
    code: str
    text: str


# --------------------------------------------------------------------------------------------
# Teleoperation
# --------------------------------------------------------------------------------------------


class TeleopCommand(_Request, kw_only=True):
    """One teleoperation command (key ``dylema/robot/<rid>/cmd/teleop``), to be repeated at
    5–20 Hz: ``crab_angle`` α [rad] relative to the body x axis (CCW), ``speed`` [m/s],
    ``yaw_rate`` [rad/s] CCW, ``mode`` gait. A zero command keeps the deadman alive and holds
    the robot still.

    Freshness and ownership (``robot_server.command_gate``): ``stamp`` the station's wall
    clock when sent [s]; ``ttl_s`` [s] how long after ``stamp`` the command may act (the robot
    caps it at its deadman); ``epoch`` the station session (drawn when the station starts);
    ``seq`` increasing within one (station, epoch): older or repeated commands are dropped, and
    a restarted station (new epoch) starts again at 1. ``release`` gives the teleop control
    back (honoured even when late: it only takes authority away)."""

    seq: Seq
    crab_angle: Angle = 0.0
    speed: Speed = 0.0
    yaw_rate: YawRate = 0.0
    mode: GaitModeName = "crab"
    ttl_s: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.3
    epoch: Epoch | None = None
    release: bool = False


class Heartbeat(_Request, kw_only=True):
    """Payload of ``dylema/station/<sid>/heartbeat`` (4 Hz): the station's ``epoch``, the
    source ``stamp`` and ``utc`` [s since 1970-01-01 UTC] the station's clock when it was sent.
    Robots use the stamps to learn each station's clock offset (the freshness of its
    commands), synchronise their clock to ``utc`` when they have no GNSS time
    (``robot_server.clock``), and count the sample itself as the heartbeat; an empty payload
    (older stations) is still a heartbeat."""

    epoch: Epoch | None = None
    utc: Annotated[float, msgspec.Meta(ge=0.0, le=1e10)] | None = None


# --------------------------------------------------------------------------------------------
# RPC
# --------------------------------------------------------------------------------------------

ErrorCode = Literal[
    "bad_json",  # the payload is not JSON (or not UTF-8)
    "invalid",  # a field is missing, of the wrong type, out of range or unknown
    "unsupported_schema",  # the request's schema version is newer than the robot's
    "unknown_verb",  # no such RPC
    "rejected",  # valid request refused in the current state (e.g. start without a mission)
    "too_large",  # the payload, or the plan it asks for, exceeds a limit of protocol.limits
    "unsupported",  # this robot cannot do it (e.g. a re-fix on an estimator without DGPS)
    "internal",  # the robot failed to carry out a valid request
]


class ErrorInfo(msgspec.Struct, kw_only=True):
    """Why a request failed: ``code`` (``ErrorCode``) and ``message`` naming the problem
    (the JSON path of the offending field, e.g. ``$.mission.points[2][0]``)."""

    code: str
    message: str


class Reply(_Message, kw_only=True):
    """Base of every RPC reply: ``ok`` and, when not ok, ``error``."""

    ok: bool
    error: ErrorInfo | None = None
    robot_id: str | None = None
    """The robot that answered (a wildcard query gets one reply per robot). None from older
    robots."""


class PathMission(msgspec.Struct, tag="path", tag_field="type", forbid_unknown_fields=True):
    """Follow a polyline: ``points`` [[x, y], …] [m], local frame, at least 2, no two equal
    consecutive points."""

    points: Annotated[list[Point2], msgspec.Meta(min_length=2, max_length=MAX_PATH_POINTS)]

    def __post_init__(self) -> None:
        for i in range(1, len(self.points)):
            (x0, y0), (x1, y1) = self.points[i - 1], self.points[i]
            if math.hypot(x1 - x0, y1 - y0) < 1e-6:
                raise ValueError(f"mission.points[{i}] repeats the previous point")


class CoverageMission(
    msgspec.Struct, tag="coverage", tag_field="type", forbid_unknown_fields=True
):
    """Cover a field: ``field`` polygon [[x, y], …] [m] (≥ 3 vertices) swept in parallel
    passes ``swath_m`` [m] apart (the detector's swath); ``angle_deg`` pass direction [deg,
    counter-clockwise from east] (None = the planner picks the shortest path); ``obstacles``
    polygons the body must avoid; ``headland_m`` [m] the clearance between the body track
    and the field's edge (None: the planner's default; ``CoverageParams.headland_m``).
    Planned by ``robot_server.planning.coverage.plan_coverage`` from the robot's position; the
    robot knows the field, so it can re-plan the rest around alarms and report remnants."""

    field: Annotated[list[Point2], msgspec.Meta(min_length=3, max_length=MAX_POLYGON_VERTICES)]
    swath_m: Annotated[float, msgspec.Meta(gt=0.05, le=10.0)] = 0.75
    angle_deg: Annotated[float, msgspec.Meta(ge=-360.0, le=360.0)] | None = None
    obstacles: Annotated[list[Annotated[list[Point2], msgspec.Meta(
        min_length=3, max_length=MAX_POLYGON_VERTICES)]], msgspec.Meta(
            max_length=MAX_OBSTACLES)] = []
    headland_m: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] | None = None


class OpenLoopMission(
    msgspec.Struct, tag="open_loop", tag_field="type", forbid_unknown_fields=True
):
    """Walk with constant commands, no path tracking (the thesis's EXP-1): ``crab_deg`` [deg]
    crab angle, ``yaw_rate_dps`` [deg/s]; ends after ``distance_m`` [m] travelled according to
    the estimate (None: never, the operator aborts it)."""

    crab_deg: Annotated[float, msgspec.Meta(ge=-180.0, le=180.0)] = 0.0
    yaw_rate_dps: Annotated[float, msgspec.Meta(ge=-30.0, le=30.0)] = 0.0
    distance_m: Annotated[float, msgspec.Meta(gt=0.0, le=100_000.0)] | None = None


class MissionLoadRequest(_Request, kw_only=True):
    """``mission.load``: a path, coverage or open-loop mission, its speed ``speed_mps`` [m/s]
    (0, 0.1] and an optional ``mission_id`` (generated when absent). Refused while a mission
    runs."""

    mission: PathMission | CoverageMission | OpenLoopMission
    speed_mps: Annotated[float, msgspec.Meta(ge=0.0, le=MAX_SPEED_MPS)] = 0.05
    mission_id: Ident | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.speed_mps <= 0 and not isinstance(self.mission, OpenLoopMission):
            raise ValueError("speed_mps: a path or coverage mission needs a speed > 0 m/s")


class MissionLoadReply(Reply, kw_only=True):
    """``mission.load`` answer: the id, the number of path segments and the path length [m]
    the robot will follow, and the path itself (local frame) for display."""

    mission_id: str | None = None
    segments: int = 0
    length_m: float = 0.0
    path: list[tuple[float, float]] = []


class MissionControlRequest(_Request, kw_only=True):
    """``mission.start`` / ``.pause`` / ``.resume`` / ``.abort``; ``mission_id`` if given must
    match the loaded mission."""

    mission_id: Ident | None = None


class EstopRequest(_Request, kw_only=True):
    """``estop``: ``action`` "engage" (any station, any time; latched) or "reset"."""

    action: Literal["engage", "reset"] = "engage"


class ModeRequest(_Request, kw_only=True):
    """``mode``: change the link-loss policy ("pause": the mission pauses when the last station
    disappears; "continue": it goes on autonomously). Absent fields are left unchanged; an
    empty request just reads the mode."""

    link_policy: Literal["pause", "continue"] | None = None


class ModeReply(Reply, kw_only=True):
    """``mode`` answer: the policy in force."""

    link_policy: str = "pause"


class ConfigRequest(_Request, kw_only=True):
    """``config``: read (empty request) or change safety parameters; absent fields unchanged.

    ``deadman_s`` [s] teleop deadman (0.1–5); ``localization_budget_m`` [m] largest 1-σ
    position uncertainty allowed in a mission; ``stall_timeout_s`` [s] how long the gait may
    hold the body at the stability floor before the robot stops; ``state_rate_hz`` [Hz];
    ``link_timeout_s`` [s] (0.2–60) how long a station's heartbeat may be silent before the
    robot counts it lost (link-loss policy)."""

    deadman_s: Annotated[float, msgspec.Meta(ge=0.1, le=5.0)] | None = None
    localization_budget_m: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] | None = None
    stall_timeout_s: Annotated[float, msgspec.Meta(ge=0.5, le=600.0)] | None = None
    state_rate_hz: Annotated[float, msgspec.Meta(ge=1.0, le=20.0)] | None = None
    link_timeout_s: Annotated[float, msgspec.Meta(ge=0.2, le=60.0)] | None = None


class ConfigReply(Reply, kw_only=True):
    """``config`` answer: every parameter in force."""

    deadman_s: float = 0.0
    localization_budget_m: float = 0.0
    stall_timeout_s: float = 0.0
    state_rate_hz: float = 0.0
    control_period_s: float = 0.0
    link_timeout_s: float = 0.0


class AlarmsRequest(_Request, kw_only=True):
    """``alarms``: replay every alarm with ``seq > since_seq`` (oldest first), at most
    ``limit``. ``epoch`` the outbox epoch ``since_seq`` counts in: when it is not the robot's
    current epoch the robot replays its current epoch from the start (the station's seqs
    belong to a lost outbox); None = the current epoch (older stations)."""

    since_seq: Annotated[int, msgspec.Meta(ge=-1, le=2**53)] = 0
    limit: Annotated[int, msgspec.Meta(ge=1, le=10_000)] = 1000
    epoch: OutboxEpoch | None = None


class AlarmsReply(Reply, kw_only=True):
    """``alarms`` answer: the alarms, the robot's highest ``last_seq`` and ``more`` when
    ``limit`` cut the list (ask again from the last seq received); ``epoch`` the robot's
    current outbox epoch ("" from older robots)."""

    alarms: list[Alarm] = []
    last_seq: int = 0
    more: bool = False
    epoch: OutboxEpoch = ""


class TerrainRequest(_Request, kw_only=True):
    """``terrain``: sample the robot's terrain map (its belief of the ground heights) on a
    regular grid over ``bounds`` (x_min, y_min, x_max, y_max) [m] (None: 10 m × 10 m about the
    robot) with at most ``max_samples`` points."""

    bounds: tuple[Finite, Finite, Finite, Finite] | None = None
    max_samples: Annotated[int, msgspec.Meta(ge=4, le=20_000)] = 4096

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.bounds is not None:
            x0, y0, x1, y1 = self.bounds
            if not (x1 > x0 and y1 > y0):
                raise ValueError(f"bounds: need x_min < x_max and y_min < y_max, got "
                                 f"{self.bounds}")
            if max(x1 - x0, y1 - y0) > 10_000.0:
                raise ValueError(f"bounds: wider than 10 km ({self.bounds})")


class TerrainGrid(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Terrain heights [m] at ``nx`` × ``ny`` grid points ``x0 + i·dx``, ``y0 + j·dy`` [m,
    local frame], row-major by y (``heights[j * nx + i]``); ``uncertainty`` I_T [m] (eq. 3.8:
    H_TM − I_T < H_true < H_TM + I_T). Between grid points the robot interpolates bilinearly;
    outside the grid it holds the nearest edge value."""

    x0: Finite
    y0: Finite
    dx: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)]
    dy: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)]
    nx: Annotated[int, msgspec.Meta(ge=1, le=4096)]
    ny: Annotated[int, msgspec.Meta(ge=1, le=4096)]
    heights: list[Annotated[float, msgspec.Meta(ge=-1e4, le=1e4)]]
    uncertainty: Annotated[float, msgspec.Meta(ge=0.0, le=0.25)] = 0.01

    def __post_init__(self) -> None:
        if len(self.heights) != self.nx * self.ny:
            raise ValueError(f"terrain: {len(self.heights)} heights for a {self.nx} × "
                             f"{self.ny} grid")


class MapLoadRequest(_Request, kw_only=True):
    """``map.load``: what the robot is told of the ground before it walks — the terrain
    prior (``terrain``, None: keep the current one) and the known forbidden zones
    (``zones``, sources ``known``/``operator``; they replace the previously loaded ones; zones
    the robot found itself — alarms, failed touchdowns — are kept). Refused while a mission
    runs."""

    terrain: TerrainGrid | None = None
    zones: Annotated[list[ForbiddenZone], msgspec.Meta(max_length=100_000)] = []

    def __post_init__(self) -> None:
        super().__post_init__()
        for i, z in enumerate(self.zones):
            if z.source not in ("known", "operator"):
                raise ValueError(f"zones[{i}].source: a loaded zone is known or operator, "
                                 f"got {z.source!r}")


class MapLoadReply(Reply, kw_only=True):
    """``map.load`` answer: how many zones the map now holds and the terrain samples taken."""

    zones: int = 0
    terrain_samples: int = 0


class TerrainReply(Reply, kw_only=True):
    """``terrain`` answer: heights [m] at ``nx`` × ``ny`` grid points ``x0 + i·dx``,
    ``y0 + j·dy``, row-major by y (``heights[j * nx + i]``); ``uncertainty`` I_T [m]
    (eq. 3.8); ``zones`` the forbidden zones as on the ``zones`` key."""

    x0: float = 0.0
    y0: float = 0.0
    dx: float = 0.0
    dy: float = 0.0
    nx: int = 0
    ny: int = 0
    heights: list[float] = []
    uncertainty: float = 0.0
    zones: list[ForbiddenZone] = []


class ZoneReleaseRequest(_Request, kw_only=True):
    """``zone.release``: withdraw forbidden zones from the robot's map — those of
    ``alarm_id`` (an alarm the operator marked false) and those listed in ``zone_ids``. Known
    zones (``map.load``) are not released this way (load a new map instead)."""

    zone_ids: Annotated[list[str], msgspec.Meta(max_length=1000)] = []
    alarm_id: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.zone_ids and self.alarm_id is None:
            raise ValueError("zone.release: give zone_ids or alarm_id")


class ZoneReleaseReply(Reply, kw_only=True):
    """``zone.release`` answer: the zones withdrawn."""

    released: list[ForbiddenZone] = []


class ReplanReply(Reply, kw_only=True):
    """``mission.replan`` answer: what the robot re-planned, and the new path [m]."""

    text: str = ""
    path: list[tuple[float, float]] = []


class ControlRequest(_Request, kw_only=True):
    """``control``: the teleop control lease. ``action`` "take" (refused while another station
    holds a live lease), "release" (only the holder) or "query" (read who holds it); ``epoch``
    the station session (as in its teleop commands)."""

    action: Literal["take", "release", "query"] = "query"
    epoch: Epoch | None = None


class ControlReply(Reply, kw_only=True):
    """``control`` answer: the ``owner`` station (None: nobody), its ``epoch`` and the lease
    time left ``lease_left_s`` [s]."""

    owner: str | None = None
    epoch: int | None = None
    lease_left_s: float = 0.0


class AcceptRefixRequest(_Request, kw_only=True):
    """``localization.accept_refix`` (no arguments): the operator, having checked the
    robot's position (by eye, a survey mark), accepts a re-fix onto the DGPS: the next fix
    of a used quality re-initialises the position whatever dead reckoning says
    (``EkfLocalizer.accept_refix``), which clears the integrity alarm and lets a mission
    stopped for ``localization_integrity`` go on by itself. ``unsupported`` on a robot whose
    estimator uses no DGPS (dead reckoning, truth)."""


class AcceptRefixReply(Reply, kw_only=True):
    """``localization.accept_refix`` answer: ``refix_pending`` (True: the next fix applies
    it) and ``refixes`` the re-fixes applied so far."""

    refix_pending: bool = False
    refixes: int = 0


class StatusReply(Reply, kw_only=True):
    """Answer of the mission-control and estop verbs: the safety state after the request and
    the mission progress."""

    safety: SafetyInfo | None = None
    mission: MissionProgress | None = None


REQUESTS: dict[str, type[_Request]] = {
    "mission.load": MissionLoadRequest,
    "mission.start": MissionControlRequest,
    "mission.pause": MissionControlRequest,
    "mission.resume": MissionControlRequest,
    "mission.abort": MissionControlRequest,
    "estop": EstopRequest,
    "mode": ModeRequest,
    "alarms": AlarmsRequest,
    "config": ConfigRequest,
    "terrain": TerrainRequest,
    "map.load": MapLoadRequest,
    "zone.release": ZoneReleaseRequest,
    "mission.replan": MissionControlRequest,
    "control": ControlRequest,
    "localization.accept_refix": AcceptRefixRequest,
}
"""Request type of each RPC verb (``protocol.keys.VERBS``)."""

REPLIES: dict[str, type[Reply]] = {
    "mission.load": MissionLoadReply,
    "mission.start": StatusReply,
    "mission.pause": StatusReply,
    "mission.resume": StatusReply,
    "mission.abort": StatusReply,
    "estop": StatusReply,
    "mode": ModeReply,
    "alarms": AlarmsReply,
    "config": ConfigReply,
    "terrain": TerrainReply,
    "map.load": MapLoadReply,
    "zone.release": ZoneReleaseReply,
    "mission.replan": ReplanReply,
    "control": ControlReply,
    "localization.accept_refix": AcceptRefixReply,
}
"""Reply type of each RPC verb."""
