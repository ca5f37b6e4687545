"""Plots of a scenario run (matplotlib, Agg backend: no display needed).

- ``gait_diagram``: support (solid) / transfer (dashed) per leg over time, as thesis
  Fig. 3.10a;
- ``margins``: stability margin ME, longitudinal margin MEL and kinematic margin C over time,
  with the ME_min floor (3.1);
- ``footholds_map``: touchdowns over the forbidden-zone map (zones filled, safety discs
  outlined, thesis 3.12), the body track, the field, obstacles and the planned path;
- ``localization_map``: true vs estimated track (with the swept area) and the position
  error over distance with the estimator's 3σ (thesis Figs. 6.21/6.29/6.33);
- ``alarms_map``: the detector's alarms over the true mines and clutter, the touchdowns and
  the ground the robot marked swept (issue 8).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402
from matplotlib.patches import Polygon as MplPolygon  # noqa: E402

from robot_server.model import LEG_NAMES  # noqa: E402
from sim.world import World  # noqa: E402

LEG_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")


def _save(fig: Any, path: Path) -> Path:
    """Lay out, write (110 dpi) and close ``fig``; returns ``path``."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def gait_diagram(t: np.ndarray, support: np.ndarray, path: Path,
                 window_s: float = 60.0) -> Path:
    """Gait timing diagram of the first ``window_s`` [s]: one row per leg (1 at the top),
    solid while the leg supports, dashed while in transfer. ``t`` (n,) [s], ``support``
    (n, 6) bool."""
    fig, ax = plt.subplots(figsize=(9, 3.2))
    sel = t <= (t[0] + window_s if len(t) else 0.0)
    tt, ss = t[sel], support[sel]
    for leg in range(6):
        y = 6 - leg
        for on, style in ((True, "-"), (False, "--")):
            yy = np.where(ss[:, leg] == on, y, np.nan)
            ax.plot(tt, yy, style, color="k" if on else "0.4", lw=2.5 if on else 1.2)
    ax.set_yticks(range(1, 7), [f"{6 - i} {LEG_NAMES[5 - i]}" for i in range(6)])
    ax.set_ylim(0.5, 6.5)
    ax.set_xlabel("t [s]")
    ax.set_title("Gait diagram (solid: support, dashed: transfer)")
    ax.grid(axis="x", alpha=0.3)
    return _save(fig, path)


def margins(t: np.ndarray, m: np.ndarray, me_min: float, path: Path) -> Path:
    """Stability margin ME, longitudinal margin MEL [m] and kinematic margin C over time;
    ``m`` (n, 3) columns ME, MEL, C."""
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    a1.plot(t, m[:, 0], label="ME (stability)")
    a1.plot(t, m[:, 1], label="MEL (longitudinal)", alpha=0.7)
    a1.axhline(me_min, color="r", ls="--", lw=1, label="ME_min")
    a1.set_ylabel("margin [m]")
    a1.legend(loc="upper right", fontsize=8)
    a1.grid(alpha=0.3)
    a2.plot(t, m[:, 2], color="tab:green", label="C (kinematic)")
    a2.axhline(0.0, color="r", ls="--", lw=1)
    a2.set_ylabel("kinematic margin")
    a2.set_xlabel("t [s]")
    a2.legend(loc="upper right", fontsize=8)
    a2.grid(alpha=0.3)
    return _save(fig, path)


def footholds_map(world: World, footholds: np.ndarray, track: np.ndarray, path: Path,
                  planned: list | None = None) -> Path:
    """Touchdowns ``footholds`` (n, 3) = leg (1..6), x, y [m] over the forbidden zones; the
    body track ``track`` (m, 2) [m]; the planned path's points ``planned`` [(x, y)] if any."""
    fig, ax = plt.subplots(figsize=(8, 6))
    if world.field is not None:
        ax.add_patch(MplPolygon(np.asarray(world.field.exterior.coords), fill=False,
                                ec="0.3", lw=1, ls=":"))
    for ob in world.obstacles:
        ax.add_patch(MplPolygon(np.asarray(ob.exterior.coords), fc="0.75", ec="0.4"))
    for z in world.forbidden:
        ax.add_patch(Circle((z.x, z.y), z.safety_m, fill=False, ec="r", lw=0.6, alpha=0.6))
        ax.add_patch(Circle((z.x, z.y), z.radius_m, fc="r", ec="none", alpha=0.6))
    if planned:
        p = np.asarray(planned)
        ax.plot(p[:, 0], p[:, 1], "--", color="0.5", lw=1, label="planned path")
    if len(track):
        ax.plot(track[:, 0], track[:, 1], "k-", lw=1, label="body track")
    for leg in range(6):
        sel = footholds[:, 0] == leg + 1
        if sel.any():
            ax.plot(footholds[sel, 1], footholds[sel, 2], "o", ms=3, color=LEG_COLOURS[leg],
                    label=f"{leg + 1} {LEG_NAMES[leg]}")
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title("Footholds and forbidden zones (filled: zone, ring: safety disc)")
    ax.legend(loc="best", fontsize=7, ncol=2)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def alarms_map(world: World, alarms: np.ndarray, feet: np.ndarray, terrain: Any,
               track: np.ndarray, path: Path) -> Path:
    """Alarms ``alarms`` (n, 2) [m] (crosses), true mines (red discs at their radius) and
    clutter (grey dots), touchdowns ``feet`` (m, 2) [m], the body track (k, 2) and the swept
    ground (``terrain.swept``, shaded) over the field."""
    fig, ax = plt.subplots(figsize=(8, 6))
    pts = [a for a in (alarms, feet, track, world.minefield.positions) if len(a)]
    if world.field is not None:
        pts.append(np.asarray(world.field.exterior.coords))
    allp = np.vstack(pts) if pts else np.zeros((1, 2))
    lo, hi = allp.min(axis=0) - 0.8, allp.max(axis=0) + 0.8
    res = 0.02
    gx, gy = np.meshgrid(np.arange(lo[0], hi[0], res), np.arange(lo[1], hi[1], res))
    sw = terrain.swept(np.stack([gx, gy], axis=-1))
    ax.contourf(gx, gy, sw.astype(float), levels=[0.5, 1.5], colors=["tab:green"], alpha=0.18)
    if world.field is not None:
        ax.add_patch(MplPolygon(np.asarray(world.field.exterior.coords), fill=False,
                                ec="0.3", lw=1, ls=":"))
    if len(track):
        ax.plot(track[:, 0], track[:, 1], "k-", lw=0.8, alpha=0.6, label="body track")
    if len(feet):
        ax.plot(feet[:, 0], feet[:, 1], ".", ms=2, color="tab:blue", label="touchdowns")
    mf = world.minefield
    for (x, y), r in zip(mf.positions[mf.is_mine], mf.radii[mf.is_mine], strict=True):
        ax.add_patch(Circle((x, y), r, fc="r", ec="darkred", alpha=0.5))
    if (~mf.is_mine).any():
        c = mf.positions[~mf.is_mine]
        ax.plot(c[:, 0], c[:, 1], "s", ms=3, color="0.4", label="clutter")
    if len(alarms):
        ax.plot(alarms[:, 0], alarms[:, 1], "x", ms=7, mew=1.5, color="k", label="alarms")
    ax.plot([], [], "o", color="r", alpha=0.5, label="mines")
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.set_title("Alarms, mines, footholds (shaded: swept ground)")
    ax.legend(loc="best", fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def localization_map(traj: np.ndarray, path: Path, *, planned: list | None = None,
                     sensor_width_m: float | None = None, world: World | None = None) -> Path:
    """Left: the true and estimated body tracks over the planned path and, when
    ``sensor_width_m`` is given, the swept area (true track buffered by half the sensor
    width, SPEC §4). Right: position error of the estimate against the distance travelled,
    with the estimator's own 3σ bound and the ±0.02 m requirement (SPEC §1), like thesis
    Figs. 6.21/6.29/6.33.

    ``traj`` (n, ≥ 9): the ``trajectory.csv`` columns t, x, y, yaw, x_est, y_est, yaw_est,
    var_x, var_y [m, m², world frame].
    """
    from robot_server.planning import swept_area

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(12, 5))
    xy, est = traj[:, 1:3], traj[:, 4:6]
    if world is not None and world.field is not None:
        a1.add_patch(MplPolygon(np.asarray(world.field.exterior.coords), fill=False,
                                ec="0.3", lw=1, ls=":"))
    if sensor_width_m and len(xy) > 1:
        swept = swept_area(xy, sensor_width_m)  # the track simplified first: long runs
        for poly in getattr(swept, "geoms", [swept]):
            a1.add_patch(MplPolygon(np.asarray(poly.exterior.coords), fc="tab:green",
                                    ec="none", alpha=0.15))
        a1.plot([], [], "s", color="tab:green", alpha=0.3, label="swept area")
    if planned:
        p = np.asarray(planned)
        a1.plot(p[:, 0], p[:, 1], "--", color="0.5", lw=1, label="planned path")
    a1.plot(xy[:, 0], xy[:, 1], "k-", lw=1.2, label="true track")
    a1.plot(est[:, 0], est[:, 1], "-", color="tab:orange", lw=1, label="estimate")
    a1.set_aspect("equal")
    a1.set_xlabel("x east [m]")
    a1.set_ylabel("y north [m]")
    a1.set_title("Body track: truth vs estimate")
    a1.legend(loc="best", fontsize=8)
    a1.grid(alpha=0.3)

    dist = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])
    err = np.hypot(*(est - xy).T)
    three_sigma = 3 * np.sqrt(np.maximum(traj[:, 7] + traj[:, 8], 0.0))
    a2.plot(dist, err, color="tab:orange", label="position error")
    if np.any(three_sigma > 0):
        a2.plot(dist, three_sigma, color="tab:blue", lw=0.8, ls="--", label="3σ (estimator)")
    a2.axhline(0.02, color="r", lw=1, ls=":", label="±0.02 m requirement")
    a2.set_xlabel("distance travelled [m]")
    a2.set_ylabel("error [m]")
    a2.set_title("Localization error over distance")
    a2.legend(loc="upper left", fontsize=8)
    a2.grid(alpha=0.3)
    return _save(fig, path)
