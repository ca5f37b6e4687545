"""The printable alarm map for deminer teams (PNG or PDF, A4 landscape, matplotlib).

Drawn in the field's UTM grid (easting/northing [m]): a labelled grid, the field boundary,
no-go zones, the swept area, every alarm coloured by status and labelled with its id, a
scale bar, a north arrow (grid north, with the grid convergence printed so a compass user
can correct), a legend and a title block (field, country/region, datum, alarm counts).
"""

from __future__ import annotations

import math
from datetime import UTC, datetime

import matplotlib

matplotlib.use("Agg")  # headless: the station prints from a server process

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon as MplPolygon  # noqa: E402

from db.export import ExportData, Progress  # noqa: E402

STATUS_STYLE: dict[str, tuple[str, str]] = {
    "unconfirmed": ("red", "o"),
    "confirmed": ("darkred", "X"),
    "false_alarm": ("grey", "s"),
    "cleared": ("green", "D"),
}
"""Marker colour and shape per alarm status."""

MAX_LABELS = 400
"""Above this many alarms only the first ``MAX_LABELS`` get an id label (a sheet stays
readable; the CSV/GPX carry every id)."""


def nice_step(span: float, target: int = 6) -> float:
    """A 1-2-5 × 10^k step [m] giving about ``target`` intervals over ``span`` [m]."""
    if span <= 0:
        return 1.0
    raw = span / target
    k = math.floor(math.log10(raw))
    for m in (1, 2, 5, 10):
        if m * 10**k >= raw:
            return float(m * 10**k)
    return float(10 ** (k + 1))


def grid_convergence_deg(lat_deg: float, lon_deg: float, zone: int) -> float:
    """Meridian (grid) convergence γ [deg] at a point of UTM ``zone``: the angle from grid
    north to true north, γ ≈ atan(tan(λ − λ₀) sin φ)."""
    lam0 = -183.0 + 6.0 * zone
    return math.degrees(math.atan(math.tan(math.radians(lon_deg - lam0))
                                  * math.sin(math.radians(lat_deg))))


def render_map(d: ExportData, out_path: str, *, fmt: str = "png", dpi: int = 200,
               progress: Progress | None = None) -> None:
    """Write the map of ``d`` to ``out_path`` as ``fmt`` ("png" or "pdf")."""
    if fmt not in ("png", "pdf"):
        raise ValueError(f"printable format must be png or pdf, got {fmt!r}")
    f = d.field
    datum = f.datum
    bx, by = np.asarray(f.boundary).T
    be, bn = datum.local_to_utm(bx, by)
    fig, ax = plt.subplots(figsize=(11.69, 8.27))  # A4 landscape [in]
    ax.add_patch(MplPolygon(np.column_stack([be, bn]), closed=True, fill=False,
                            edgecolor="goldenrod", lw=2, label="field boundary"))
    if d.swept_local is not None and not d.swept_local.is_empty:
        first = True
        for g in getattr(d.swept_local, "geoms", [d.swept_local]):
            if g.geom_type != "Polygon":
                continue
            ex = np.asarray(g.exterior.coords)
            e, n = datum.local_to_utm(ex[:, 0], ex[:, 1])
            ax.add_patch(MplPolygon(np.column_stack([e, n]), closed=True, color="palegreen",
                                    alpha=0.5, lw=0, label="swept" if first else None))
            first = False
    for i, poly in enumerate(f.no_go):
        px, py = np.asarray(poly).T
        e, n = datum.local_to_utm(px, py)
        ax.add_patch(MplPolygon(np.column_stack([e, n]), closed=True, hatch="xx",
                                fill=False, edgecolor="black",
                                label="no-go" if i == 0 else None))
    status = d.columns["status"]
    for s, (colour, marker) in STATUS_STYLE.items():
        sel = status == s
        if np.any(sel):
            ax.scatter(d.easting[sel], d.northing[sel], c=colour, marker=marker, s=18,
                       zorder=5, label=f"{s.replace('_', ' ')} ({int(sel.sum())})")
    n_label = min(d.n, MAX_LABELS)
    ids = d.columns["id"]
    for i in range(n_label):
        ax.annotate(str(ids[i]), (d.easting[i], d.northing[i]), xytext=(3, 3),
                    textcoords="offset points", fontsize=5, zorder=6)
        if progress is not None and i % 100 == 0:
            progress(i, d.n)

    e_all = np.concatenate([be, d.easting])
    n_all = np.concatenate([bn, d.northing])
    e0, e1 = float(e_all.min()), float(e_all.max())
    n0, n1 = float(n_all.min()), float(n_all.max())
    pad = 0.06 * max(e1 - e0, n1 - n0, 1.0)
    ax.set_xlim(e0 - pad, e1 + pad)
    ax.set_ylim(n0 - pad, n1 + pad)
    ax.set_aspect("equal", adjustable="datalim")
    step = nice_step(max(e1 - e0, n1 - n0) + 2 * pad)
    xl, yl = ax.get_xlim(), ax.get_ylim()
    ax.set_xticks(np.arange(math.ceil(xl[0] / step) * step, xl[1], step))
    ax.set_yticks(np.arange(math.ceil(yl[0] / step) * step, yl[1], step))
    ax.ticklabel_format(useOffset=False, style="plain")
    ax.tick_params(labelsize=7)
    ax.grid(True, lw=0.4, color="0.6")
    ax.set_xlabel(f"UTM {d.zone} easting [m]  (EPSG {datum.epsg}, grid {step:g} m)")
    ax.set_ylabel(f"UTM {d.zone} northing [m]")

    # Scale bar: a 1-2-5 length of about a fifth of the view, bottom left.
    xl, yl = ax.get_xlim(), ax.get_ylim()
    bar = nice_step((xl[1] - xl[0]) / 5.0, 1)
    x0 = xl[0] + 0.04 * (xl[1] - xl[0])
    y0 = yl[0] + 0.04 * (yl[1] - yl[0])
    ax.plot([x0, x0 + bar], [y0, y0], color="black", lw=4, solid_capstyle="butt", zorder=7)
    ax.plot([x0, x0 + bar / 2], [y0, y0], color="white", lw=2, solid_capstyle="butt",
            zorder=8)
    ax.text(x0 + bar / 2, y0 + 0.015 * (yl[1] - yl[0]), f"{bar:g} m", ha="center",
            fontsize=8, zorder=8)
    # North arrow (grid north is straight up in this projection).
    lat_c, lon_c = datum.local_to_latlon(float(np.mean(bx)), float(np.mean(by)))
    gamma = grid_convergence_deg(float(lat_c), float(lon_c), datum.zone)
    xa = xl[1] - 0.06 * (xl[1] - xl[0])
    ya = yl[1] - 0.16 * (yl[1] - yl[0])
    ax.annotate("N", xy=(xa, ya + 0.1 * (yl[1] - yl[0])), xytext=(xa, ya),
                ha="center", fontsize=12, fontweight="bold", zorder=9,
                arrowprops={"arrowstyle": "-|>", "lw": 2, "color": "black"})
    ax.text(xa, ya - 0.03 * (yl[1] - yl[0]), f"grid north\nγ = {gamma:+.2f}°", ha="center",
            va="top", fontsize=6)
    ax.legend(loc="upper left", fontsize=7, framealpha=0.9)
    place = ", ".join(p for p in (f.region, f.country) if p)
    printed = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    ax.set_title(f"DYLEMA alarm map — field {f.name}" + (f" ({place})" if place else "")
                 + f"\n{d.n} alarms · datum EPSG {datum.epsg} origin E {datum.easting:.2f} "
                 f"N {datum.northing:.2f} · printed {printed}", fontsize=10)
    if d.n > MAX_LABELS:
        ax.text(0.99, 0.01, f"labels on the first {MAX_LABELS} of {d.n} alarms",
                transform=ax.transAxes, ha="right", fontsize=6)
    fig.tight_layout()
    fig.savefig(out_path, format=fmt, dpi=dpi)
    plt.close(fig)
    if progress is not None:
        progress(d.n, d.n)
