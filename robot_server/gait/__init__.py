"""SILO6's free gait (SPEC §2, thesis chapter 3, Appendix D).

Public API: ``FreeGait``, ``GaitParams``, ``TerrainMap`` and the interface types of
``robot_server.gait.types``.
"""

from robot_server.gait.free_gait import FreeGait
from robot_server.gait.params import GaitParams
from robot_server.gait.terrain import TerrainMap
from robot_server.gait.types import (
    Foothold,
    GaitCommand,
    GaitMode,
    GaitOutput,
    LegPhase,
    SensedState,
    StopReason,
)

__all__ = [
    "FreeGait",
    "Foothold",
    "GaitCommand",
    "GaitMode",
    "GaitOutput",
    "GaitParams",
    "LegPhase",
    "SensedState",
    "StopReason",
    "TerrainMap",
]
