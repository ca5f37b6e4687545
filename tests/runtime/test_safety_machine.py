"""The safety state machine, with explicit time."""

from __future__ import annotations

import math

import pytest

from robot_server.safety import Reason, Rejected, SafetyMachine, SafetyParams, SafetyState

S = SafetyState


def running() -> SafetyMachine:
    m = SafetyMachine()
    m.load_mission(0.0, 0)
    m.start(0.0, 0)
    return m


def test_mission_lifecycle_start_pause_resume_done():
    m = SafetyMachine()
    with pytest.raises(Rejected, match="no mission loaded"):
        m.start(0.0, 0)
    m.load_mission(0.0, 0)
    assert m.start(1.0, 10).state is S.MISSION and m.moving_source == "mission"
    assert m.pause(2.0, 20).state is S.PAUSED and m.status.reason is Reason.OPERATOR
    assert m.moving_source is None
    assert m.resume(3.0, 30).state is S.MISSION
    with pytest.raises(Rejected, match="abort it first"):
        m.load_mission(3.5, 35)
    st = m.mission_done(4.0, 40)
    assert (st.state, st.reason, st.tick) == (S.IDLE, Reason.MISSION_DONE, 40)
    assert [c.state for c in m.take_changes()] == [S.MISSION, S.PAUSED, S.MISSION, S.IDLE]


def test_teleop_deadman_stops_after_half_a_second():
    m = SafetyMachine()  # deadman_s = 0.5 (DESIGN)
    m.teleop(10.0, 100)
    assert m.tick(10.5, 105).state is S.TELEOP  # exactly 0.5 s: still alive
    st = m.tick(10.6, 106)
    assert (st.state, st.reason) == (S.STOPPED, Reason.DEADMAN)
    assert m.teleop(11.0, 110).state is S.TELEOP  # a new command takes control again


def test_teleop_refused_during_a_mission_and_estop():
    m = running()
    with pytest.raises(Rejected):
        m.teleop(1.0, 1)
    m.estop(1.0, 1)
    with pytest.raises(Rejected):
        m.teleop(1.1, 2)


def test_estop_is_latched_from_any_state_until_reset():
    for prepare in (lambda m: None, lambda m: m.teleop(0.0, 0),
                    lambda m: (m.load_mission(0, 0), m.start(0, 0))):
        m = SafetyMachine()
        prepare(m)
        assert m.estop(1.0, 10, local=True).reason is Reason.ESTOP_LOCAL
        for call in (m.start, m.resume, m.pause):
            with pytest.raises(Rejected):
                call(1.5, 15)
        assert m.tick(99.0, 990, position_sigma_m=9.0).state is S.ESTOPPED
        assert m.link_lost(99.0, 990).state is S.ESTOPPED
        after = m.reset_estop(2.0, 20)
        assert after.state is (S.PAUSED if m.mission_loaded else S.IDLE)
    with pytest.raises(Rejected, match="not engaged"):
        SafetyMachine().reset_estop(0.0, 0)


def test_localization_budget_stops_a_mission_only():
    m = running()  # budget 0.10 m
    assert m.tick(1.0, 1, position_sigma_m=0.10).state is S.MISSION
    st = m.tick(1.1, 2, position_sigma_m=0.11)
    assert (st.state, st.reason) == (S.STOPPED, Reason.LOCALIZATION)
    assert "0.110" in st.detail
    assert m.resume(2.0, 3).state is S.MISSION
    t = SafetyMachine()
    t.teleop(0.0, 0)  # the operator drives by sight: no localization stop
    assert t.tick(0.1, 1, position_sigma_m=5.0).state is S.TELEOP


def test_stability_floor_stops_only_when_it_persists():
    m = SafetyMachine(SafetyParams(stall_timeout_s=2.0))
    m.load_mission(0.0, 0)
    m.start(0.0, 0)
    for k in range(20):  # 1.9 s held at the floor: the free gait's normal speed gating
        assert m.tick(0.1 * k, k, stability_stop=True).state is S.MISSION
    m.tick(2.0, 20, stability_stop=False)  # the gate opened: the timer restarts
    for k in range(21, 43):  # held from 2.1 s to 4.2 s: > 2 s
        m.tick(0.1 * k, k, stability_stop=True)
    assert (m.status.state, m.status.reason) == (S.STUCK, Reason.STABILITY)


def test_no_foothold_stops_only_when_it_persists():
    # A lifted tripod waits a few ticks for the arm to sweep the ground ahead: that is
    # walking. No valid foothold for the whole stall timeout is a stop, with its reason.
    m = SafetyMachine(SafetyParams(stuck_timeout_s=2.0))
    m.load_mission(0.0, 0)
    m.start(0.0, 0)
    for k in range(20):
        assert m.tick(0.1 * k, k, no_foothold=True).state is S.MISSION
    st = m.tick(2.0, 20, no_foothold=True)
    assert (st.state, st.reason) == (S.STUCK, Reason.NO_FOOTHOLD)
    assert "no valid foothold for 2 s" in st.detail
    # Ways out: the operator drives it (teleop takes control from stuck) or resumes.
    assert m.teleop(2.1, 21).state is S.TELEOP
    m2 = SafetyMachine(SafetyParams(stuck_timeout_s=0.5))
    m2.load_mission(0.0, 0)
    m2.start(0.0, 0)
    m2.tick(0.0, 0, no_foothold=True)
    assert m2.tick(0.6, 6, no_foothold=True).state is S.STUCK
    assert m2.resume(1.0, 10).state is S.MISSION


def test_link_loss_pauses_by_default_and_continues_by_policy():
    m = running()
    assert m.tick(1.0, 1).state is S.MISSION
    st = m.link_lost(1.1, 2)
    assert (st.state, st.reason) == (S.PAUSED, Reason.LINK_LOST)
    assert m.resume(5.0, 50).state is S.MISSION  # a station came back and said so
    c = running()
    c.set_link_policy("continue")
    assert c.link_lost(1.1, 2).state is S.MISSION
    # Only a running mission is paused: teleop has its own deadman, idle has nothing to stop.
    t = SafetyMachine()
    t.teleop(0.0, 0)
    assert t.link_lost(0.1, 1).state is S.TELEOP
    assert SafetyMachine().link_lost(0.0, 0).state is S.IDLE


@pytest.mark.parametrize(("field", "value"), [("deadman_s", 0.0), ("localization_budget_m", 0.0),
                                              ("stall_timeout_s", 0.1), ("link_policy", "x")])
def test_params_out_of_bounds_are_named(field, value):
    with pytest.raises(ValueError, match=field):
        SafetyParams(**{field: value}).validate()


def test_estimator_budget_flag_stops_and_the_returning_fix_resumes():
    m = running()
    st = m.tick(1.0, 1, position_sigma_m=0.012, budget_exceeded=True)  # 2σ = 0.024 > 0.02
    assert (st.state, st.reason) == (S.STOPPED, Reason.LOCALIZATION)
    assert m.tick(1.1, 2, position_sigma_m=0.012, budget_exceeded=True).state is S.STOPPED
    assert m.tick(1.2, 3, position_sigma_m=0.008, budget_exceeded=False).state is S.MISSION


def test_a_fault_freezes_like_an_estop_until_reset():
    m = running()
    st = m.fault(1.0, 10, "ValueError: pose: non-finite")
    assert (st.state, st.reason) == (S.ESTOPPED, Reason.FAULT)
    with pytest.raises(Rejected):
        m.resume(1.1, 11)
    assert m.reset_estop(2.0, 20).state is S.PAUSED  # the mission is kept, paused


def test_the_protocol_lists_every_state_and_reason():
    from protocol.messages import SAFETY_REASONS, SAFETY_STATES

    assert SAFETY_STATES == tuple(s.value for s in SafetyState)
    assert SAFETY_REASONS == tuple(r.value for r in Reason)


def test_protection_level_over_the_alert_limit_stops_and_resumes_by_itself():
    """Issue 14: PL > alert limit (0.063 m, the swath geometry) stops a mission as
    localization_integrity; it resumes by itself once the PL is back below it."""
    from robot_server.localization.integrity import ALERT_LIMIT_M, alert_limit_m

    assert SafetyParams().alert_limit_m == ALERT_LIMIT_M == pytest.approx(alert_limit_m(),
                                                                           abs=1e-9)
    m = running()
    assert m.tick(1.0, 1, protection_level_m=0.063).state is S.MISSION  # at the limit: walk
    st = m.tick(1.1, 2, protection_level_m=0.064)
    assert (st.state, st.reason) == (S.STOPPED, Reason.INTEGRITY)
    assert "0.064" in st.detail and "0.063" in st.detail
    assert m.tick(1.2, 3, protection_level_m=0.07).state is S.STOPPED
    st = m.tick(1.3, 4, protection_level_m=0.03)
    assert (st.state, st.detail) == (S.MISSION, "fix consistent again")
    assert m.tick(1.4, 5, protection_level_m=float("nan")).state is S.MISSION  # not computed


def test_integrity_alarm_stops_refuses_resume_and_clears_with_a_consistent_fix():
    m = running()
    why = "DGPS disagrees with dead reckoning: 5 consecutive fixes rejected (first d² = 2500)"
    st = m.tick(1.0, 1, protection_level_m=0.02, integrity_alarm=why, budget_exceeded=True)
    assert (st.state, st.reason) == (S.STOPPED, Reason.INTEGRITY) and why in st.detail
    with pytest.raises(Rejected, match="accept a re-fix"):
        m.resume(1.5, 2)  # the operator cannot walk on a position he cannot trust
    assert m.tick(2.0, 3, integrity_alarm=why, budget_exceeded=True).state is S.STOPPED
    # The alarm clears (consistent fixes again, or the accepted re-fix applied); the
    # estimator's budget flag clears with it.
    assert m.tick(3.0, 4, protection_level_m=0.03).state is S.MISSION
    # Teleop stays possible while stopped for integrity: the operator drives by sight.
    m.tick(4.0, 5, integrity_alarm=why)
    assert m.teleop(4.1, 6).state is S.TELEOP
    assert m.tick(4.2, 7, integrity_alarm=why).state is S.TELEOP


def test_integrity_and_budget_stops_hand_over_to_each_other():
    m = running()
    st = m.tick(1.0, 1, budget_exceeded=True)
    assert st.reason is Reason.LOCALIZATION
    st = m.tick(1.1, 2, budget_exceeded=True, integrity_alarm="x")
    assert (st.state, st.reason) == (S.STOPPED, Reason.INTEGRITY)
    st = m.tick(1.2, 3, budget_exceeded=True)  # alarm gone, sigma budget still exceeded
    assert (st.state, st.reason) == (S.STOPPED, Reason.LOCALIZATION)
    assert m.resume(1.3, 4).state is S.MISSION  # the budget stop keeps its operator resume
    with pytest.raises(ValueError, match="alert_limit_m"):
        SafetyParams(alert_limit_m=0.0).validate()


def still(t: float) -> tuple[float, float, float]:
    return (0.0, 0.0, 0.0)


def walk(m: SafetyMachine, t0: float, t1: float, pose, *, speed: float = 0.05,
         yaw_rate: float = 0.0, flags=lambda t: {}) -> SafetyState:
    """Ticks at 10 Hz from ``t0`` to ``t1`` [s] with the body at ``pose(t)`` = (x, y, yaw),
    the mission asking for ``speed`` [m/s] and ``yaw_rate`` [rad/s], the gait reporting
    ``flags(t)``; the state at the end."""
    for k in range(round(t0 * 10), round(t1 * 10) + 1):
        t = k / 10
        x, y, yaw = pose(t)
        m.tick(t, k, position=(x, y), yaw=yaw, asked_speed_mps=speed, asked_yaw_rate=yaw_rate,
               **flags(t))
        if m.status.state is not S.MISSION:
            break
    return m.status.state


def test_a_body_asked_to_move_that_neither_moves_nor_turns_is_stuck_whatever_the_gait_says():
    """The watchdog behind the gait's reasons: a gait that holds the body with no reason
    (for kinematic travel, six feet down) once left the robot standing in state mission for
    good. Asked to move for stall_timeout_s (20 s) without moving 5 cm or turning 0.1 rad,
    the robot is stuck with reason no_progress; a twitching body (±3 cm) is still stuck."""
    m = running()
    assert walk(m, 0.0, 19.9, lambda t: (1.0 + 0.03 * math.sin(t), 2.0, 0.3)) is S.MISSION
    assert walk(m, 20.0, 20.1, lambda t: (1.0, 2.0, 0.3)) is S.STUCK
    assert m.status.reason is Reason.NO_PROGRESS and "in 20 s" in m.status.detail
    # The mission's ways on resume it: the window starts again, it does not fire at once.
    m.resume(20.2, 202)
    assert walk(m, 20.3, 40.0, lambda t: (1.0, 2.0, 0.3)) is S.MISSION
    assert walk(m, 40.1, 40.5, lambda t: (1.0, 2.0, 0.3)) is S.STUCK


def test_walking_spinning_slow_missions_and_asked_stands_are_progress():
    m = running()  # walking at 0.05 m/s, or spinning in place at 0.05 rad/s: never stuck
    assert walk(m, 0.0, 60.0, lambda t: (0.05 * t, 0.0, 0.0)) is S.MISSION
    assert walk(m, 60.1, 120.0, lambda t: (3.0, 0.0, 0.05 * t), speed=0.0,
                yaw_rate=0.05) is S.MISSION
    # A motion asked at 0.002 m/s needs 25 s for 5 cm: its window is 2 × 5 cm / v = 50 s;
    # a turn in place asked at 0.004 rad/s: 2 × 0.1 rad / ω = 50 s. Walking at 0.05 m/s
    # with a slight heading correction, the quicker of the two counts (20 s).
    for speed, yaw_rate, limit in ((0.002, 0.0, 50.0), (0.0, 0.004, 50.0),
                                   (0.05, 0.0005, 20.0)):
        m = running()
        assert walk(m, 0.0, limit - 1.0, still, speed=speed, yaw_rate=yaw_rate) is S.MISSION
        assert walk(m, limit - 0.9, limit + 0.2, still, speed=speed,
                    yaw_rate=yaw_rate) is S.STUCK, (speed, yaw_rate)
    # Creeping 1 mm/s at 0.05 m/s asked is stuck: 2 cm in 20 s.
    m = running()
    assert walk(m, 0.0, 21.0, lambda t: (0.001 * t, 0.0, 0.0)) is S.STUCK
    # Not asked for motion (an open-loop stand, the tracker's zero command): never.
    m = running()
    assert walk(m, 0.0, 60.0, still, speed=0.0) is S.MISSION
    # Teleop is the operator's to judge.
    m = SafetyMachine()
    for k in range(300):
        m.teleop(k / 10, k)
        m.tick(k / 10, k, position=(0, 0), yaw=0.0, asked_speed_mps=0.05)
    assert m.status.state is S.TELEOP


def test_a_hold_the_gait_reports_keeps_its_own_reason():
    # Asked to move and standing from 0 s, held at the stability floor from 10 s: the
    # watchdog's 20 s pass while the hold is timed; the hold says stuck at 30 s, as itself.
    m = running()
    assert walk(m, 0.0, 29.9, still,
                flags=lambda t: {"stability_stop": t >= 10.0}) is S.MISSION
    assert walk(m, 30.0, 30.1, still, flags=lambda t: {"stability_stop": True}) is S.STUCK
    assert m.status.reason is Reason.STABILITY
