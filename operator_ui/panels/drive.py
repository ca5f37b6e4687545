"""Teleoperation panel: gait, crab angle, speed, yaw rate and the hold-to-drive toggle.

The operator ticks **Hold to drive** to stream commands to the selected robot and unticks it
to stop; closing the page, pressing E-STOP or selecting another robot also releases it (see
``operator_ui.teleop``). Angles are entered in degrees (operator units) and converted here.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import viser

from operator_ui.teleop import TeleopSetpoint
from protocol import messages as m

if TYPE_CHECKING:
    from operator_ui.app import Station


class DrivePanel:
    def __init__(self, station: Station) -> None:
        self.station = station
        gui = station.server.gui
        p = station.teleop.params
        self.mode = gui.add_dropdown("Gait", ("crab", "circular", "spin"), initial_value="crab")
        self.crab = gui.add_slider("Crab angle [deg]", -180, 180, 5, 0,
                                   hint="Direction of motion relative to the body x axis, CCW")
        self.speed = gui.add_slider("Drive speed [m/s]", 0.0, p.max_speed, 0.005, 0.05)
        self.yaw = gui.add_slider("Yaw rate [deg/s]", -round(math.degrees(p.max_yaw_rate)),
                                  round(math.degrees(p.max_yaw_rate)), 1, 0)
        self.hold = gui.add_checkbox(
            "Hold to drive", False,
            hint="Streams commands while ticked; untick (or close the page) and the robot "
                 "stops within 0.5 s",
        )
        self.status = gui.add_markdown("Not driving.")
        self.reset = gui.add_button("Reset E-STOP", color="gray",
                                    hint="Release a latched e-stop on the selected robot")

        for h in (self.mode, self.crab, self.speed, self.yaw):
            h.on_update(lambda _: self._push_setpoint())

        @self.hold.on_update
        def _(ev: viser.GuiEvent) -> None:
            if self.hold.value:
                rid = station.selected
                if rid is None:
                    self.hold.value = False
                    self.status.content = "**No robot selected.**"
                    return
                self._push_setpoint()
                owner = ev.client.client_id if ev.client is not None else -1
                station.teleop.engage(rid, owner)
                self.status.content = f"**DRIVING {rid}** — untick to stop."
            else:
                station.teleop.release()
                self.status.content = "Not driving."

        @self.reset.on_click
        def _(_: viser.GuiEvent) -> None:
            try:
                rep = station.call("estop", m.EstopRequest(action="reset",
                                                           station=station.station_id))
                station.panels.say("E-STOP reset." if rep.ok else
                                   f"Reset refused: {rep.error.message if rep.error else ''}")
            except Exception as e:  # noqa: BLE001 - shown to the operator
                station.panels.say(f"Reset failed: {e}")

    def _push_setpoint(self) -> None:
        self.station.teleop.set_setpoint(TeleopSetpoint(
            crab_angle=math.radians(float(self.crab.value)),
            speed=float(self.speed.value),
            yaw_rate=math.radians(float(self.yaw.value)),
            mode=str(self.mode.value),
        ))

    def release_ui(self) -> None:
        """Untick the hold control (the streamer is released by the caller)."""
        self.station.teleop.release()
        if self.hold.value:
            self.hold.value = False
        self.status.content = "Not driving."

    def refresh(self) -> None:
        pass
