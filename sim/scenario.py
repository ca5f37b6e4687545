"""Scenario files for the headless runner (DESIGN "Headless scenario runner", a contract).

A scenario is a JSON object in local metres; every key but ``mission`` is optional::

    seed, backend, duration_s, datum, terrain, field, forbidden, mines, clutter, obstacles,
    start, speed_mps, localization, sensors, mission

plus these optional extension keys (additive to the contract):

- ``dt_s`` [s] control period, (0, 1], default 0.1 (SPEC §1).
- ``effects``: list of ``{"type": "backlash" | "foot_slip", ...}`` (``sim.effects``).
- ``gait``: ``robot_server.gait.params.GaitParams`` overrides, e.g. ``{"k_ev": 0.05}``.
- ``terrain_map``: ``{"uncertainty_m": I_T, "height_error_m": RMS map error}`` (3.4).
- ``mission.distance_m`` for ``open_loop``: stop after this distance along the estimate.
- ``localization_config``: ``robot_server.localization.LocalizationConfig.from_dict`` block.

``load_scenario(path)`` / ``parse_scenario(dict)`` return a frozen ``Scenario`` or raise
``ScenarioError`` whose message is one line naming the key (``mission.points[2]: …``).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from protocol.geo import Datum
from robot_server.gait.params import GaitParams
from robot_server.localization import LocalizationConfig
from sim.effects import Effect, effect_from_dict
from sim.sensors import SensorsConfig
from sim.world import SAFETY_FACTOR_DEFAULT, Clutter, ForbiddenZone, Mine, TerrainSpec, World

Backend = Literal["kinematic", "mujoco"]
LocalizationKind = Literal["ekf", "dr1", "dr2", "odometry", "truth"]
MissionType = Literal["coverage", "path", "open_loop"]
Point = tuple[float, float]


class ScenarioError(ValueError):
    """A scenario that cannot be run; the message names the offending key in one line."""


@dataclass(frozen=True)
class Start:
    """Start pose: x, y [m, world], yaw_deg [deg] counter-clockwise from east."""

    x: float = 0.0
    y: float = 0.0
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class Mission:
    """What the robot is asked to do.

    - ``open_loop``: constant ``crab_deg`` [deg] and ``yaw_rate_dps`` [deg/s] at the scenario
      speed, no tracking; optional ``distance_m`` [m] ends it.
    - ``path``: follow ``points`` [[x, y], …] [m] (chapter-7 tracking).
    - ``coverage``: plan parallel swaths ``swath_m`` [m] apart over ``field`` and follow them.
    """

    type: MissionType
    crab_deg: float = 0.0
    yaw_rate_dps: float = 0.0
    distance_m: float | None = None
    points: tuple[Point, ...] = ()
    swath_m: float = 0.75


@dataclass(frozen=True)
class TerrainMapSpec:
    """The robot's terrain belief: uncertainty I_T [m] and the RMS error of its heights [m]."""

    uncertainty_m: float = 0.01
    height_error_m: float = 0.0


@dataclass(frozen=True)
class Scenario:
    """A parsed, validated scenario (see the module docstring for the keys)."""

    mission: Mission
    seed: int = 0
    backend: Backend = "kinematic"
    duration_s: float = 600.0
    dt_s: float = 0.1
    datum: Datum = Datum()
    terrain: TerrainSpec = TerrainSpec()
    field: tuple[Point, ...] | None = None
    forbidden: tuple[ForbiddenZone, ...] = ()
    mines: tuple[Mine, ...] = ()
    clutter: tuple[Clutter, ...] = ()
    obstacles: tuple[tuple[Point, ...], ...] = ()
    start: Start = Start()
    speed_mps: float = 0.05
    localization: LocalizationKind = "truth"
    sensors: dict = dataclasses.field(default_factory=dict)
    """The raw ``sensors`` block (validated by ``sim.sensors.SensorsConfig.from_dict``)."""
    localization_config: dict = dataclasses.field(default_factory=dict)
    """The raw ``localization_config`` block (``LocalizationConfig.from_dict``)."""
    effects: tuple[Effect, ...] = ()
    gait: GaitParams = GaitParams()
    terrain_map: TerrainMapSpec = TerrainMapSpec()
    keys: frozenset[str] = frozenset()
    """The top-level keys the file actually gave."""

    def world(self) -> World:
        """The true world of this scenario."""
        return World.build(self.terrain, self.field, self.forbidden, self.obstacles,
                           self.mines, self.clutter)


# ---------------------------------------------------------------------- parsing helpers
TOP_KEYS = (
    "seed", "backend", "duration_s", "dt_s", "datum", "terrain", "field", "forbidden", "mines",
    "clutter", "obstacles", "start", "speed_mps", "localization", "sensors", "mission",
    "effects", "gait", "terrain_map", "localization_config",
)


def _err(key: str, msg: str) -> ScenarioError:
    return ScenarioError(f"{key}: {msg}")


def _obj(v: Any, key: str, allowed: tuple[str, ...]) -> dict:
    if not isinstance(v, dict):
        raise _err(key or "scenario", f"expected an object, got {type(v).__name__}")
    for k in v:
        if k not in allowed:
            raise _err(f"{key}.{k}" if key else k,
                       f"unknown key (allowed: {', '.join(allowed)})")
    return v


def _num(d: dict, k: str, key: str, default: float | None, lo: float = -math.inf,
         hi: float = math.inf, lo_open: bool = False) -> float | None:
    name = f"{key}.{k}" if key else k
    if k not in d:
        return default
    v = d[k]
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise _err(name, f"expected a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise _err(name, f"must be finite, got {v}")
    if v < lo or v > hi or (lo_open and v == lo):
        lo_s = f"({lo}" if lo_open else f"[{lo}"
        raise _err(name, f"must be in {lo_s}, {hi}], got {v}")
    return v


def _int(d: dict, k: str, key: str, default: int, lo: int, hi: int) -> int:
    name = f"{key}.{k}" if key else k
    if k not in d:
        return default
    v = d[k]
    if isinstance(v, bool) or not isinstance(v, int):
        raise _err(name, f"expected an integer, got {v!r}")
    if not lo <= v <= hi:
        raise _err(name, f"must be in [{lo}, {hi}], got {v}")
    return v


def _choice(d: dict, k: str, key: str, default: str | None, options: tuple[str, ...]) -> Any:
    name = f"{key}.{k}" if key else k
    if k not in d:
        if default is None:
            raise _err(name, "missing (required)")
        return default
    v = d[k]
    if v not in options:
        raise _err(name, f"must be one of {', '.join(options)}, got {v!r}")
    return v


def _point(v: Any, name: str) -> Point:
    if (not isinstance(v, list | tuple) or len(v) != 2
            or any(isinstance(c, bool) or not isinstance(c, int | float) for c in v)
            or not all(math.isfinite(c) for c in v)):
        raise _err(name, f"expected [x, y] finite numbers, got {v!r}")
    return (float(v[0]), float(v[1]))


def _points(v: Any, name: str, min_len: int) -> tuple[Point, ...]:
    if not isinstance(v, list):
        raise _err(name, f"expected a list of [x, y] points, got {type(v).__name__}")
    pts = tuple(_point(p, f"{name}[{i}]") for i, p in enumerate(v))
    if len(pts) < min_len:
        raise _err(name, f"needs at least {min_len} points, got {len(pts)}")
    return pts


def _polygon(v: Any, name: str) -> tuple[Point, ...]:
    from shapely.geometry import Polygon

    pts = _points(v, name, 3)
    poly = Polygon(pts)
    if not poly.is_valid or poly.area <= 0:
        raise _err(name, "is not a simple polygon with positive area")
    return pts


def _list(d: dict, k: str) -> list:
    v = d.get(k, [])
    if not isinstance(v, list):
        raise _err(k, f"expected a list, got {type(v).__name__}")
    return v


# ---------------------------------------------------------------------- parsing
def parse_scenario(d: Any) -> Scenario:
    """A ``Scenario`` from a decoded JSON object; raises ``ScenarioError`` naming the key."""
    d = _obj(d, "", TOP_KEYS)
    kw: dict[str, Any] = {"keys": frozenset(d)}
    kw["seed"] = _int(d, "seed", "", 0, 0, 2**32 - 1)
    kw["backend"] = _choice(d, "backend", "", "kinematic", ("kinematic", "mujoco"))
    kw["duration_s"] = _num(d, "duration_s", "", 600.0, 0.0, 1e6, lo_open=True)
    kw["dt_s"] = _num(d, "dt_s", "", 0.1, 0.0, 1.0, lo_open=True)
    kw["speed_mps"] = _num(d, "speed_mps", "", 0.05, 0.0, 0.2)
    kw["localization"] = _choice(d, "localization", "", "truth",
                                 ("ekf", "dr1", "dr2", "odometry", "truth"))
    if "datum" in d:
        dd = _obj(d["datum"], "datum", ("epsg", "easting", "northing"))
        base = Datum()
        epsg = _int(dd, "epsg", "datum", base.epsg, 1024, 32767)
        try:
            kw["datum"] = Datum(epsg, _num(dd, "easting", "datum", base.easting),
                                _num(dd, "northing", "datum", base.northing))
        except ValueError as exc:
            raise _err("datum", str(exc)) from None
    if "terrain" in d:
        td = _obj(d["terrain"], "terrain", ("type", "base_z", "slope_deg", "direction_deg",
                                             "amplitude_m", "wavelength_m", "seed"))
        spec = TerrainSpec(
            type=_choice(td, "type", "terrain", "flat", ("flat", "slope", "rough")),
            base_z=_num(td, "base_z", "terrain", 0.0, -1e4, 1e4),
            slope_deg=_num(td, "slope_deg", "terrain", 0.0, 0.0, 30.0),
            direction_deg=_num(td, "direction_deg", "terrain", 0.0),
            amplitude_m=_num(td, "amplitude_m", "terrain", 0.0, 0.0, 0.2),
            wavelength_m=_num(td, "wavelength_m", "terrain", 1.0, 0.05, 50.0),
            seed=_int(td, "seed", "terrain", kw["seed"], 0, 2**32 - 1),
        )
        kw["terrain"] = spec
    if "field" in d:
        kw["field"] = _polygon(d["field"], "field")
    zones = []
    for i, z in enumerate(_list(d, "forbidden")):
        key = f"forbidden[{i}]"
        z = _obj(z, key, ("x", "y", "radius_m", "safety_m"))
        for k in ("x", "y", "radius_m"):
            if k not in z:
                raise _err(f"{key}.{k}", "missing (required)")
        r = _num(z, "radius_m", key, None, 0.0, 5.0, lo_open=True)
        s = _num(z, "safety_m", key, SAFETY_FACTOR_DEFAULT * r, r, 10.0)
        zones.append(ForbiddenZone(_num(z, "x", key, None), _num(z, "y", key, None), r, s))
    kw["forbidden"] = tuple(zones)
    mines = []
    for i, m in enumerate(_list(d, "mines")):
        key = f"mines[{i}]"
        m = _obj(m, key, ("x", "y", "depth_m", "metal_g", "radius_m"))
        for k in ("x", "y"):
            if k not in m:
                raise _err(f"{key}.{k}", "missing (required)")
        mines.append(Mine(_num(m, "x", key, None), _num(m, "y", key, None),
                          _num(m, "depth_m", key, 0.05, 0.0, 1.0),
                          _num(m, "metal_g", key, 1.0, 0.0, 1e5),
                          _num(m, "radius_m", key, 0.04, 0.0, 1.0, lo_open=True)))
    kw["mines"] = tuple(mines)
    clutter = []
    for i, c in enumerate(_list(d, "clutter")):
        key = f"clutter[{i}]"
        c = _obj(c, key, ("x", "y", "metal_g", "depth_m", "radius_m"))
        for k in ("x", "y"):
            if k not in c:
                raise _err(f"{key}.{k}", "missing (required)")
        clutter.append(Clutter(_num(c, "x", key, None), _num(c, "y", key, None),
                               _num(c, "metal_g", key, 0.5, 0.0, 1e5),
                               _num(c, "depth_m", key, 0.02, 0.0, 1.0),
                               _num(c, "radius_m", key, 0.01, 0.0, 1.0, lo_open=True)))
    kw["clutter"] = tuple(clutter)
    obstacles = []
    for i, o in enumerate(_list(d, "obstacles")):
        key = f"obstacles[{i}]"
        o = _obj(o, key, ("polygon",))
        if "polygon" not in o:
            raise _err(f"{key}.polygon", "missing (required)")
        obstacles.append(_polygon(o["polygon"], f"{key}.polygon"))
    kw["obstacles"] = tuple(obstacles)
    if "start" in d:
        sd = _obj(d["start"], "start", ("x", "y", "yaw_deg"))
        kw["start"] = Start(_num(sd, "x", "start", 0.0), _num(sd, "y", "start", 0.0),
                            _num(sd, "yaw_deg", "start", 0.0, -360.0, 360.0))
    if "sensors" in d:
        sd = _obj(d["sensors"], "sensors", ("dgps", "compass", "inclinometer", "encoders",
                                            "detector"))
        try:
            SensorsConfig.from_dict({k: v for k, v in sd.items() if k != "detector"})
        except ValueError as exc:
            raise _err("sensors", str(exc).removeprefix("sensors: ")) from None
        kw["sensors"] = sd
    if "localization_config" in d:
        try:
            LocalizationConfig.from_dict(d["localization_config"])
        except (ValueError, TypeError) as exc:
            raise _err("localization_config", str(exc)) from None
        kw["localization_config"] = d["localization_config"]
    kw["effects"] = tuple(_effect(e, i) for i, e in enumerate(_list(d, "effects")))
    if "gait" in d:
        kw["gait"] = _gait(d["gait"])
    if "terrain_map" in d:
        tm = _obj(d["terrain_map"], "terrain_map", ("uncertainty_m", "height_error_m"))
        u = _num(tm, "uncertainty_m", "terrain_map", 0.01, 0.0, 0.2)
        kw["terrain_map"] = TerrainMapSpec(u, _num(tm, "height_error_m", "terrain_map", 0.0,
                                                   0.0, 0.2))
    if "mission" not in d:
        raise _err("mission", "missing (required)")
    kw["mission"] = _mission(d["mission"], kw.get("field"))
    return Scenario(**kw)


def _effect(e: Any, i: int) -> Effect:
    try:
        return effect_from_dict(e)
    except ValueError as exc:
        raise _err(f"effects[{i}]", str(exc)) from None


def _gait(g: Any) -> GaitParams:
    allowed = tuple(GaitParams.__dataclass_fields__)
    g = _obj(g, "gait", allowed)
    kw: dict[str, Any] = {}
    for k, v in g.items():
        want = type(getattr(GaitParams(), k))
        if want is int and (isinstance(v, bool) or not isinstance(v, int)):
            raise _err(f"gait.{k}", f"expected an integer, got {v!r}")
        if want is not int and v is not None and (isinstance(v, bool)
                                                  or not isinstance(v, int | float)):
            raise _err(f"gait.{k}", f"expected a number, got {v!r}")
        kw[k] = v if want is int or v is None else float(v)
    try:
        return GaitParams(**kw).validate()
    except ValueError as exc:
        raise _err("gait", str(exc)) from None


def _mission(m: Any, field_pts: Any) -> Mission:
    m = _obj(m, "mission", ("type", "crab_deg", "yaw_rate_dps", "distance_m", "points",
                            "swath_m"))
    kind = _choice(m, "type", "mission", None, ("coverage", "path", "open_loop"))
    extra = {"open_loop": ("points", "swath_m"), "path": ("crab_deg", "yaw_rate_dps",
             "distance_m", "swath_m"), "coverage": ("crab_deg", "yaw_rate_dps", "distance_m",
                                                    "points")}[kind]
    for k in extra:
        if k in m:
            raise _err(f"mission.{k}", f"not a key of a {kind!r} mission")
    if kind == "open_loop":
        return Mission(kind, crab_deg=_num(m, "crab_deg", "mission", 0.0, -180.0, 180.0),
                       yaw_rate_dps=_num(m, "yaw_rate_dps", "mission", 0.0, -30.0, 30.0),
                       distance_m=_num(m, "distance_m", "mission", None, 0.0, 1e5,
                                       lo_open=True))
    if kind == "path":
        if "points" not in m:
            raise _err("mission.points", "missing (required for a 'path' mission)")
        return Mission(kind, points=_points(m["points"], "mission.points", 2))
    if field_pts is None:
        raise _err("field", "missing (required for a 'coverage' mission)")
    return Mission(kind, swath_m=_num(m, "swath_m", "mission", 0.75, 0.05, 10.0, lo_open=True))


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file; ``ScenarioError`` (one line) on any problem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read ({exc.strerror})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{p.name}: malformed JSON at line {exc.lineno} column "
                            f"{exc.colno}: {exc.msg}") from None
    return parse_scenario(data)
