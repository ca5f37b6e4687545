"""Complete-coverage planning for the minefield survey (SPEC §4, thesis 7.2).

Public API (world frame, metres)::

    plan_coverage(field, params, *, obstacles=(), start=None) -> CoveragePath
    replan_coverage(field, previous, *, swept, start, obstacles=(), new_obstacles=(),
                    blocked=(), params) -> CoveragePath
    swept_area(track, sensor_width_m) -> shapely geometry
    coverage_fraction(target, swept, cell_m=0.05) -> float
"""

from robot_server.planning.coverage import CoverageParams, plan_coverage, replan_coverage
from robot_server.planning.path import CoveragePath, Segment, SegmentKind
from robot_server.planning.swept import coverage_fraction, swept_area

__all__ = [
    "CoverageParams",
    "CoveragePath",
    "Segment",
    "SegmentKind",
    "coverage_fraction",
    "plan_coverage",
    "replan_coverage",
    "swept_area",
]
