"""Position integrity through the one robot loop over real Zenoh (issue 14): a robot server on
the simulator whose DGPS starts sending wrong fixes flagged RTK fixed stops its mission for
``localization_integrity`` and says why in telemetry; the station accepts a re-fix
(``localization.accept_refix``) and the mission goes on by itself."""

from __future__ import annotations

from harness import StateLog, client_session, wait_for, wait_ready, write_scenario

from protocol import messages as m
from protocol.client import Station
from robot_server.localization.integrity import ALERT_LIMIT_M

MISFIX_T0_S = 40.0
"""Robot time [s] of the first wrong fix: after the mission has started on most machines
(the simulator runs 10× real time; a slower start only means the mission starts stopped)."""
MISFIX_OFFSET_M = 0.3
"""East offset [m] of every wrong fix: ~80 σ of the DGPS, far outside the gate."""


def first_after(log: StateLog, after: m.RobotState, pred, timeout: float, what: str
                ) -> m.RobotState:
    """The first state received after ``after`` for which ``pred`` holds (however short
    the moment: the log keeps every sample)."""
    def find():
        return next((st for st in log.snapshot() if st.seq > after.seq and pred(st)), None)
    return wait_for(find, timeout, what)


def test_a_misfix_stops_the_mission_and_an_accepted_refix_resumes_it(robot, tmp_path):
    scenario = write_scenario(
        tmp_path, localization="ekf",
        sensors={"dgps": {"misfixes": [{"t0": MISFIX_T0_S, "t1": 10_000.0,
                                        "offset_m": [MISFIX_OFFSET_M, 0.0]}]}})
    r = robot(rate=10.0, scenario=scenario)
    with client_session(r.endpoint) as s:
        station = Station(s, "op1")
        c = station.robot(r.rid, timeout_s=20)
        log = StateLog(c)
        wait_ready(c, r)
        # A mission starts only under a live station's lease: the robot counts this one once
        # its first heartbeat arrives (on a loaded machine after the first states).
        x, y = log.wait(lambda st: st.tick > 0 and st.safety.stations > 0, 10,
                        "telemetry from a robot that counts this station").pose.x, 0.5
        load = c.call("mission.load", m.MissionLoadRequest(
            mission=m.PathMission(points=[(x, y), (x + 5.0, y)]), speed_mps=0.05,
            mission_id="walk"))
        assert load.ok, load.error
        before = log.last()
        start = c.call("mission.start")
        assert start.ok, start.error
        started = first_after(log, before, lambda st: st.safety.state in ("mission", "stopped"),
                              10, "the mission to run")

        # Before the misfix (the EKF under the realistic default model): PL below AL.
        healthy = [st for st in log.snapshot() if 0 < st.t < MISFIX_T0_S]  # after tick 1
        assert healthy and all(st.integrity is not None for st in healthy)
        good = healthy[-1].integrity
        assert good.alert_limit_m == ALERT_LIMIT_M and good.refix_supported
        assert 0 < good.protection_level_m < good.alert_limit_m
        assert good.integrity_alarm is None and good.gated_fixes == 0

        # Five wrong fixes in a row (0.5 s at 10 Hz) raise the alarm and stop the mission,
        # within 2 s of the first (issue 14's "done when"), with the reason in telemetry.
        stop = first_after(log, before, lambda st: st.safety.reason ==
                           "localization_integrity", 120, "the integrity stop")
        assert stop.safety.state == "stopped"
        assert stop.t - max(MISFIX_T0_S, started.t) < 2.0
        assert "DGPS disagrees with dead reckoning" in stop.safety.detail
        bad = stop.integrity
        assert "DGPS disagrees with dead reckoning" in bad.integrity_alarm
        assert bad.consecutive_rejections >= 5 and bad.gated_fixes >= 5
        assert bad.mahalanobis2 > 100 and not bad.refix_pending and bad.refixes == 0
        assert abs(bad.innovation[0]) > 0.2  # the fix is ~0.3 m east of the estimate
        resume = c.call("mission.resume")
        assert not resume.ok and resume.error.code == "rejected"

        # The operator checks the position and accepts a re-fix: applied at the next fix,
        # the alarm clears and the mission goes on by itself (no mission.resume).
        rep = c.accept_refix()
        assert rep.ok, rep.error
        assert isinstance(rep, m.AcceptRefixReply) and rep.refix_pending
        going = first_after(log, stop, lambda st: st.safety.state == "mission"
                            and st.integrity.refixes == 1, 30,
                            "the mission to go on after the re-fix")
        assert going.integrity.integrity_alarm is None and not going.integrity.refix_pending
        # Re-fixed onto the (wrong) DGPS: the estimate now carries the fix's offset — the
        # operator's decision, which is why the robot never takes it by itself.
        assert abs((going.pose.x - going.true_pose.x) - MISFIX_OFFSET_M) < 0.05
        print(f"integrity stop {stop.t - max(MISFIX_T0_S, started.t):.2f} s after the first "
              f"bad fix (robot clock); mission again {going.t - stop.t:.1f} s after the stop")
        texts = [e.text for e in log.events if e.code == "refix_accepted"]
        assert texts and "re-fix accepted by station op1" in texts[0]
        assert c.call("mission.abort").ok

