"""The robot's safety state machine (pure logic; the caller passes the time).

States (``SafetyState``) and what moves between them::

    idle ──teleop cmd──▶ teleop ──deadman──▶ stopped(reason)
      │                   │                        │  ▲
      └─mission.start─▶ mission ──mission.pause──▶ paused │  │
                          │  ▲ ──link lost (pause)─▶ paused │  │
                          │  └──────mission.resume──────────┘  │
                          ├──localization────────────────────────┘
                          └──the gait cannot move on (no foothold, stability floor)──▶ stuck

``stopped`` is left by the operator: ``mission.resume`` (when a mission is loaded) or a teleop
command — except ``stopped(localization)``, which goes back to ``mission`` by itself once the
uncertainty is back within budget (SPEC §3: stop until the DGPS fix returns), and
``stopped(localization_integrity)`` (issue 14: the protection level above the alert limit, or
an integrity alarm), which ``mission.resume`` cannot leave: it goes back to ``mission`` by
itself once the fix is consistent again, or once the operator's accepted re-fix
(``EkfLocalizer.accept_refix``) has been applied and cleared the alarm. ``stuck`` (from a
mission or teleop) says the gait has found no way on for a while; the robot loop first tries
its own way out (a detour or a re-plan around the blocking zones, ``RobotLoop``), and the
operator has three: release a zone (an alarm marked false), re-plan from here, or drive the
robot out by hand (teleop takes control from ``stuck``).
``estopped`` is latched: only ``reset`` leaves it. Link loss follows
``SafetyParams.link_policy`` (pause, the default, or continue autonomously).

Times are the robot's monotonic clock [s]; every method takes ``now`` explicitly, so the
machine is deterministic and unit-testable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from enum import StrEnum
from typing import Annotated, Literal

from msgspec import Meta

from robot_server import config
from robot_server.localization.integrity import ALERT_LIMIT_M


class SafetyState(StrEnum):
    """What the robot is allowed to do."""

    IDLE = "idle"
    """Standing, no command source: body speed 0, gait keeps its legs on the ground."""
    TELEOP = "teleop"
    """Following the teleoperation stream; the deadman stops it when the stream stops."""
    MISSION = "mission"
    """Following the loaded mission autonomously (path tracker → gait)."""
    PAUSED = "paused"
    """Mission suspended by an operator or by link loss; ``mission.resume`` continues it."""
    STOPPED = "stopped"
    """Stopped by a safety condition (``Reason``); the operator must resume or drive."""
    STUCK = "stuck"
    """The gait cannot move on (``Reason.NO_FOOTHOLD`` or ``STABILITY`` for a while): stands
    on its feet; the loop tries a detour, the operator may release a zone, re-plan or drive."""
    ESTOPPED = "estopped"
    """Emergency stop: joints frozen where they are; latched until ``estop reset``."""


STALL_MOVE_M = 0.05
"""[m] a body that moved this far since a hold began is not stuck (``SafetyMachine.tick``)."""
STALL_TURN_RAD = 0.1
"""[rad] nor one that turned this far (a spin holds the position: ``SafetyMachine.tick``)."""
STALL_GRACE_S = 5.0
"""[s] a hold ends when the gait has reported none for this long (longer than one retry of
a tripod that found no foothold: 3 s searching, then 1.6 s putting its feet back)."""


class Reason(StrEnum):
    """Why the robot is paused, stopped or estopped."""

    NONE = "none"
    OPERATOR = "operator"
    """Paused by an operator's ``mission.pause``."""
    DEADMAN = "teleop_deadman"
    """No teleop command for ``deadman_s``."""
    LINK_LOST = "station_link_lost"
    """The last station was lost during a mission: its liveliness token disappeared or its
    heartbeat stopped for ``link_timeout_s``."""
    LOCALIZATION = "localization_budget_exceeded"
    """The estimator flags its budget, or the position 1-σ is above ``localization_budget_m``,
    during a mission; clears by itself when the fix returns."""
    STABILITY = "stability_margin_at_floor"
    """The gait held the body at the stability floor for ``stall_timeout_s``."""
    NO_FOOTHOLD = "no_valid_foothold"
    """The gait found no valid foothold for its lifted tripod for ``stuck_timeout_s``."""
    ESTOP_STATION = "estop_station"
    """E-stop requested by a station."""
    ESTOP_LOCAL = "estop_local"
    """E-stop from the robot's local signal (SIGUSR1 or the e-stop file)."""
    FAULT = "fault"
    """The control loop failed (an exception in localization, tracking or the gait)."""
    MISSION_DONE = "mission_done"
    MISSION_ABORTED = "mission_aborted"
    SWEEP_BLOCKED = "sweep_blocked"
    """The detector's sweep gate held a motion the mission asked for, for ``stall_timeout_s``:
    the ground that motion needs is not swept and the arm cannot sweep it from here (waiting
    for the arm's next pass takes seconds, not this long)."""
    INTEGRITY = "localization_integrity"
    """The protection level exceeds ``alert_limit_m`` or the estimator raised an integrity
    alarm (the DGPS disagrees with dead reckoning) during a mission; clears by itself when
    the fix is consistent again (or after the operator's re-fix), not by ``mission.resume``."""
    NO_PROGRESS = "no_progress"
    """The mission asked for motion and the body neither moved ``STALL_MOVE_M`` nor turned
    ``STALL_TURN_RAD`` for ``stall_timeout_s`` (longer for a slow motion) while the gait
    reported no hold of its own: the watchdog behind the gait's reasons (a gait that holds
    the body for kinematic travel with six feet down says nothing — it once stood still for
    good that way, in state ``mission``)."""


@dataclass(frozen=True)
class SafetyParams:
    """Safety parameters.

    - ``deadman_s`` [s] (0.1–5, default 0.5): longest gap between teleop commands.
    - ``localization_budget_m`` [m] (> 0, default 0.10): outer cap on the position 1-σ
      (sqrt(max eigenvalue of the x-y covariance)) during a mission, on top of the
      estimator's own budget flag (SPEC §1, 2σ ≤ 0.02 m for the EKF).
    - ``stall_timeout_s`` [s] (0.5–600, default 20): the free gait stops the body at the
      stability floor as part of normal walking (thesis 3.8) — only a stop that lasts longer
      than this is a stop (``stuck``).
    - ``stuck_timeout_s`` [s] (0.5–600, default 8): how long the gait may find no valid
      foothold (it waits for the arm to sweep ahead, then puts its tripod back down) before
      the robot is ``stuck``.
    - ``link_policy``: "pause" (default) or "continue" when the station link is lost.
    - ``link_timeout_s`` [s] (0.2–60, default 1.5): a station that sends heartbeats counts as
      lost once none arrived for this long (wall clock), even if its liveliness token stays.
    - ``alert_limit_m`` [m] (> 0, default ``ALERT_LIMIT_M`` = 0.063): the largest protection
      level a mission may walk with, from the swath geometry (the feet must stay on swept
      ground, ``robot_server.localization.integrity.alert_limit_m``).
    """

    deadman_s: Annotated[float, Meta(ge=0.1, le=5.0, description=
                         "longest gap between teleop commands [s]")] = 0.5
    localization_budget_m: Annotated[float, Meta(gt=0.0, le=100.0, description=
                                     "outer cap on the position 1-σ during a mission "
                                     "[m]")] = 0.10
    stall_timeout_s: Annotated[float, Meta(ge=0.5, le=600.0, description=
                               "a gait stop longer than this is stuck [s]")] = 20.0
    stuck_timeout_s: Annotated[float, Meta(ge=0.5, le=600.0, description=
                               "how long the gait may find no valid foothold [s]")] = 8.0
    link_policy: Annotated[Literal["pause", "continue"], Meta(description=
                           "what a lost station link does")] = "pause"
    link_timeout_s: Annotated[float, Meta(ge=0.2, le=60.0, description=
                              "station lost after no heartbeat for this long [s]")] = 1.5
    alert_limit_m: Annotated[float, Meta(gt=0.0, le=10.0, description=
                             "largest protection level a mission may walk with [m]")] = \
        ALERT_LIMIT_M

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first parameter out of bounds."""
        config.check(self)


@dataclass(frozen=True)
class SafetyStatus:
    """The machine's state: ``state``, ``reason``, ``since`` [s] and ``tick`` of entry,
    ``detail`` free text."""

    state: SafetyState = SafetyState.IDLE
    reason: Reason = Reason.NONE
    since: float = 0.0
    tick: int = 0
    detail: str = ""


class Rejected(Exception):
    """A valid request that the current state refuses (reply code ``rejected``)."""


class SafetyMachine:
    """The safety state machine. Methods return the new ``SafetyStatus`` (``status`` too) and
    raise ``Rejected`` for a request not allowed in the current state (state unchanged)."""

    def __init__(self, params: SafetyParams | None = None) -> None:
        self.params = params or SafetyParams()
        self.params.validate()
        self.status = SafetyStatus()
        self.mission_loaded = False
        self.last_teleop: float | None = None
        self._stall_since: float | None = None
        self._stall_seen = 0.0
        self._nofoot_since: float | None = None
        self._stall_at: tuple[float, float] | None = None
        self._still: tuple[float, float, float, float] | None = None
        """(since [s], x [m], y [m], yaw [rad]): where the progress watchdog's window began."""
        self._changes: list[SafetyStatus] = []
        self.pose_in_doubt = False
        """The last tick's localization was over its budget or its integrity was bad
        (``tick``), whatever the state: the gait sets no foot down at such a pose."""

    # -- helpers ----------------------------------------------------------------------------

    def _go(self, state: SafetyState, reason: Reason, now: float, tick: int,
            detail: str = "") -> SafetyStatus:
        if (state, reason) != (self.status.state, self.status.reason):
            self._still = None
            self.status = SafetyStatus(state, reason, now, tick, detail)
            self._changes.append(self.status)
        return self.status

    def take_changes(self) -> list[SafetyStatus]:
        """The statuses entered since the last call (for events), oldest first."""
        out, self._changes = self._changes, []
        return out

    @property
    def moving_source(self) -> str | None:
        """"teleop", "mission" or None: who may command motion now."""
        return {SafetyState.TELEOP: "teleop", SafetyState.MISSION: "mission"}.get(
            self.status.state
        )

    def set_params(self, params: SafetyParams) -> None:
        """Replace the parameters (validated first; ``ValueError`` leaves them unchanged)."""
        params.validate()
        self.params = params

    def set_link_policy(self, policy: str) -> None:
        """Set the link-loss policy ("pause" or "continue")."""
        self.set_params(replace(self.params, link_policy=policy))

    # -- operator requests ------------------------------------------------------------------

    def load_mission(self, now: float, tick: int) -> SafetyStatus:
        """A mission was loaded; refused while one runs or the robot is estopped."""
        if self.status.state in (SafetyState.MISSION, SafetyState.PAUSED):
            raise Rejected(f"a mission is {self.status.state.value}: abort it first")
        if self.status.state is SafetyState.ESTOPPED:
            raise Rejected("e-stop engaged: reset it first")
        self.mission_loaded = True
        return self.status

    def start(self, now: float, tick: int) -> SafetyStatus:
        """``mission.start``: from idle or stopped with a loaded mission."""
        if not self.mission_loaded:
            raise Rejected("no mission loaded: call mission.load first")
        if self.status.state in (SafetyState.IDLE, SafetyState.STOPPED, SafetyState.TELEOP,
                                 SafetyState.STUCK):
            self._stall_since = self._nofoot_since = None
            return self._go(SafetyState.MISSION, Reason.NONE, now, tick)
        raise Rejected(f"cannot start a mission while {self.status.state.value}")

    def pause(self, now: float, tick: int) -> SafetyStatus:
        """``mission.pause``: from mission (a paused mission stays paused)."""
        if self.status.state is SafetyState.MISSION:
            return self._go(SafetyState.PAUSED, Reason.OPERATOR, now, tick)
        if self.status.state is SafetyState.PAUSED:
            return self.status
        raise Rejected(f"no mission running (state {self.status.state.value})")

    def resume(self, now: float, tick: int, detail: str = "") -> SafetyStatus:
        """``mission.resume``: from paused, stopped or stuck when a mission is loaded (not
        from ``stopped(localization_integrity)``, which clears by itself)."""
        if not self.mission_loaded:
            raise Rejected("no mission loaded")
        if self.status.state is SafetyState.STOPPED and self.status.reason is Reason.INTEGRITY:
            raise Rejected("localization integrity: the mission resumes by itself once the fix "
                           "is consistent again, or accept a re-fix (localization.accept_refix)")
        if self.status.state in (SafetyState.PAUSED, SafetyState.STOPPED, SafetyState.STUCK):
            self._stall_since = self._nofoot_since = None
            return self._go(SafetyState.MISSION, Reason.NONE, now, tick, detail)
        if self.status.state is SafetyState.MISSION:
            return self.status
        raise Rejected(f"cannot resume while {self.status.state.value}")

    def abort(self, now: float, tick: int) -> SafetyStatus:
        """``mission.abort``: drop the mission; the robot goes idle (unless estopped)."""
        if not self.mission_loaded:
            raise Rejected("no mission loaded")
        self.mission_loaded = False
        if self.status.state is SafetyState.ESTOPPED:
            return self.status
        return self._go(SafetyState.IDLE, Reason.MISSION_ABORTED, now, tick)

    def mission_done(self, now: float, tick: int) -> SafetyStatus:
        """The tracker reached the end of the path."""
        self.mission_loaded = False
        if self.status.state is SafetyState.MISSION:
            return self._go(SafetyState.IDLE, Reason.MISSION_DONE, now, tick)
        return self.status

    def estop(self, now: float, tick: int, *, local: bool = False,
              detail: str = "") -> SafetyStatus:
        """E-stop from a station or the local signal: always accepted, latched."""
        if self.status.state is SafetyState.ESTOPPED:
            return self.status
        reason = Reason.ESTOP_LOCAL if local else Reason.ESTOP_STATION
        return self._go(SafetyState.ESTOPPED, reason, now, tick, detail)

    def fault(self, now: float, tick: int, detail: str) -> SafetyStatus:
        """The control software failed: freeze like an e-stop (latched, reset to leave)."""
        if self.status.state is SafetyState.ESTOPPED:
            return self.status
        return self._go(SafetyState.ESTOPPED, Reason.FAULT, now, tick, detail)

    def reset_estop(self, now: float, tick: int) -> SafetyStatus:
        """Leave the e-stop: to paused if a mission is loaded (resume explicitly), else idle."""
        if self.status.state is not SafetyState.ESTOPPED:
            raise Rejected("e-stop is not engaged")
        if self.mission_loaded:
            return self._go(SafetyState.PAUSED, Reason.OPERATOR, now, tick, "after e-stop reset")
        return self._go(SafetyState.IDLE, Reason.NONE, now, tick)

    def teleop(self, now: float, tick: int) -> SafetyStatus:
        """A teleop command arrived. Takes control from idle, stopped, stuck and paused (the
        mission stays loaded and can be resumed); ignored while a mission runs or estopped."""
        if self.status.state in (SafetyState.MISSION, SafetyState.ESTOPPED):
            raise Rejected(f"teleop ignored while {self.status.state.value}")
        self.last_teleop = now
        return self._go(SafetyState.TELEOP, Reason.NONE, now, tick)

    # -- per-tick checks --------------------------------------------------------------------

    def link_lost(self, now: float, tick: int) -> SafetyStatus:
        """No station supervises the running mission any more (the robot server's
        ``LinkSupervisor`` says when): pause under the "pause" policy, go on under
        "continue"."""
        if self.status.state is SafetyState.MISSION and self.params.link_policy == "pause":
            return self._go(SafetyState.PAUSED, Reason.LINK_LOST, now, tick)
        return self.status

    def tick(self, now: float, tick: int, *, position_sigma_m: float | None = None,
             budget_exceeded: bool = False, stability_stop: bool = False,
             no_foothold: bool = False, protection_level_m: float | None = None,
             integrity_alarm: str | None = None, sweep_blocked: str | None = None,
             position: tuple[float, float] | None = None, yaw: float | None = None,
             asked_speed_mps: float = 0.0,
             asked_yaw_rate: float = 0.0) -> SafetyStatus:
        """Apply the automatic stops for this control tick.

        - ``position_sigma_m`` [m] the localization's position 1-σ (None: unknown);
          ``budget_exceeded`` the estimator's own budget flag. Either stops a mission; it
          resumes by itself once both are back within budget (SPEC §3: "stop until the fix
          returns").
        - ``protection_level_m`` [m] the estimator's protection level (None/nan: not
          computed) and ``integrity_alarm`` its alarm (None: none): PL > ``alert_limit_m`` or
          an alarm stops a mission as ``Reason.INTEGRITY``, which resumes by itself once both
          are clear (issue 14).
        - ``stability_stop`` the gait gated the speed at the stability floor this tick.
        - ``no_foothold`` the gait found no valid foothold this tick (stops the robot once it
          has lasted ``stuck_timeout_s``); ``stability_stop`` or ``sweep_blocked`` (the sweep
          gate's reason for holding a motion the mission asked for, None: not held) once it
          has lasted ``stall_timeout_s``. A hold lasts while the body (``position`` (x, y)
          [m], None: unknown) has not moved ``STALL_MOVE_M`` from where it began and the gait
          has not gone ``STALL_GRACE_S`` without one: the gait's own retries (a tripod that
          puts its feet back down and lifts again) interrupt the flags without freeing it.
        - ``asked_speed_mps`` [m/s] and ``asked_yaw_rate`` [rad/s] the motion the mission
          asked of the gait, with the body at ``position`` and ``yaw`` [rad]: the progress
          watchdog stops it as ``Reason.NO_PROGRESS`` once the body has neither moved
          ``STALL_MOVE_M`` nor turned ``STALL_TURN_RAD`` from where the window began for
          ``stall_timeout_s``, or, if longer, for the time the asked motion needs to move
          2 ``STALL_MOVE_M`` or turn 2 ``STALL_TURN_RAD`` (the quicker of the two), unless a
          hold above is being timed (it names its own reason). Ticks that ask for no motion
          close the window.
        """
        st = self.status.state
        loc_exceeded = budget_exceeded or (
            position_sigma_m is not None and position_sigma_m > self.params.localization_budget_m)
        pl_over = (protection_level_m is not None and math.isfinite(protection_level_m)
                   and protection_level_m > self.params.alert_limit_m)
        integrity_bad = pl_over or integrity_alarm is not None
        self.pose_in_doubt = loc_exceeded or integrity_bad
        if st is SafetyState.STOPPED and self.mission_loaded and self.status.reason in (
                Reason.LOCALIZATION, Reason.INTEGRITY):
            if integrity_bad:
                return self._go(SafetyState.STOPPED, Reason.INTEGRITY, now, tick,
                                self._integrity_detail(protection_level_m, integrity_alarm))
            if loc_exceeded:
                return self._go(SafetyState.STOPPED, Reason.LOCALIZATION, now, tick,
                                self._budget_detail(position_sigma_m))
            why = ("fix consistent again" if self.status.reason is Reason.INTEGRITY
                   else "localization back within budget")
            return self._go(SafetyState.MISSION, Reason.NONE, now, tick, why)
        if st is SafetyState.TELEOP and self.last_teleop is not None:
            if now - self.last_teleop > self.params.deadman_s:
                return self._go(SafetyState.STOPPED, Reason.DEADMAN, now, tick,
                                f"no teleop command for {now - self.last_teleop:.2f} s")
        if st not in (SafetyState.TELEOP, SafetyState.MISSION):
            self._stall_since = self._nofoot_since = None
            return self.status
        if no_foothold:
            if self._nofoot_since is None:
                self._nofoot_since = now
        else:
            self._nofoot_since = None
        if stability_stop or no_foothold or sweep_blocked:
            # All are part of normal walking for a while: the gait waits at the stability
            # floor (thesis 3.8), or for the arm to sweep ground ahead before a foothold is
            # valid. Only a hold that lasts means the robot is stuck: no valid foothold for
            # ``stuck_timeout_s`` on end, or any hold, with the gait's retries in between,
            # for ``stall_timeout_s`` without the body getting anywhere.
            if self._stall_since is None:
                self._stall_since, self._stall_at = now, position
            self._stall_seen = now
            if (self._nofoot_since is not None
                    and now - self._nofoot_since >= self.params.stuck_timeout_s):
                self._stall_since = self._nofoot_since = None
                return self._go(SafetyState.STUCK, Reason.NO_FOOTHOLD, now, tick,
                                f"no valid foothold for {self.params.stuck_timeout_s:g} s")
            limit = self.params.stall_timeout_s
            if now - self._stall_since >= limit:
                self._stall_since = self._nofoot_since = None
                if no_foothold:
                    return self._go(SafetyState.STUCK, Reason.NO_FOOTHOLD, now, tick,
                                    f"no valid foothold, with retries, for {limit:g} s")
                if sweep_blocked and not stability_stop:
                    return self._go(SafetyState.STUCK, Reason.SWEEP_BLOCKED, now, tick,
                                    f"held by the sweep gate for {limit:g} s: {sweep_blocked}")
                return self._go(SafetyState.STUCK, Reason.STABILITY, now, tick,
                                f"held at the stability floor for {limit:g} s")
        elif self._stall_since is not None and (
                now - self._stall_seen > STALL_GRACE_S or position is None
                or self._stall_at is None
                or math.dist(position, self._stall_at) >= STALL_MOVE_M):
            self._stall_since = None
        if st is SafetyState.MISSION:
            if integrity_bad:
                return self._go(SafetyState.STOPPED, Reason.INTEGRITY, now, tick,
                                self._integrity_detail(protection_level_m, integrity_alarm))
            if loc_exceeded:
                return self._go(SafetyState.STOPPED, Reason.LOCALIZATION, now, tick,
                                self._budget_detail(position_sigma_m))
            return self._watch_progress(now, tick, position, yaw, abs(asked_speed_mps),
                                        abs(asked_yaw_rate))
        self._still = None
        return self.status

    def _watch_progress(self, now: float, tick: int, position: tuple[float, float] | None,
                        yaw: float | None, speed: float, yaw_rate: float) -> SafetyStatus:
        """The progress watchdog of ``tick`` (``Reason.NO_PROGRESS``)."""
        if not (speed > 1e-9 or yaw_rate > 1e-9) or position is None or yaw is None:
            self._still = None
            return self.status
        w = self._still
        if (w is None or math.hypot(position[0] - w[1], position[1] - w[2]) >= STALL_MOVE_M
                or abs(math.remainder(yaw - w[3], 2 * math.pi)) >= STALL_TURN_RAD):
            self._still = (now, position[0], position[1], yaw)
            return self.status
        need = min(2 * STALL_MOVE_M / speed if speed > 1e-9 else math.inf,
                   2 * STALL_TURN_RAD / yaw_rate if yaw_rate > 1e-9 else math.inf)
        limit = max(self.params.stall_timeout_s, need)
        # A hold the gait reports is timed above and names its own reason.
        if now - w[0] < limit or self._stall_since is not None:
            return self.status
        return self._go(SafetyState.STUCK, Reason.NO_PROGRESS, now, tick,
                        f"asked to move, neither moved {STALL_MOVE_M * 100:g} cm nor turned "
                        f"{math.degrees(STALL_TURN_RAD):.0f}° in {now - w[0]:.0f} s")

    def _budget_detail(self, position_sigma_m: float | None) -> str:
        sigma = "?" if position_sigma_m is None else f"{position_sigma_m:.3f}"
        return (f"position sigma {sigma} m over budget (cap "
                f"{self.params.localization_budget_m:.3f} m)")

    def _integrity_detail(self, pl: float | None, alarm: str | None) -> str:
        if alarm is not None:
            return f"integrity alarm: {alarm}"
        # To the tenth of a millimetre: "0.063 above 0.063" said nothing.
        return (f"protection level {pl:.4f} m above the alert limit "
                f"{self.params.alert_limit_m:.4f} m")
