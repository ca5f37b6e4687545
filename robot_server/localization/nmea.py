"""NMEA 0183 GGA sentences from the DGPS (thesis 6.3, Appendix C): parse and write.

``parse_gga`` turns one line into a ``GgaFix`` or a ``GgaRejection`` carrying the reason; it
never raises, whatever the bytes (a DGPS on a serial line delivers truncated and corrupted
lines). ``format_gga`` writes a valid sentence with its checksum (used by the simulated DGPS,
``sim/sensors.py``).

GGA fields used: UTC time, latitude, longitude, fix quality ρ (field 6: 0 invalid, 1 autonomous,
2 differential, 4 RTK fixed, 5 RTK float — SPEC Table 6.1), number of satellites, HDOP ζ,
altitude.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache, reduce
from operator import xor

import pynmea2

ACCEPTED_TALKERS: frozenset[str] = frozenset({"GP", "GN"})
"""Talker ids accepted by default: GPS and multi-constellation receivers."""
FIX_QUALITIES: frozenset[int] = frozenset({1, 2, 3, 4, 5, 6, 7, 8})


@dataclass(frozen=True)
class GgaFix:
    """One GGA position: ``lat``/``lon`` [deg, WGS84], ``quality`` ρ, ``hdop`` ζ [-], ``sats``,
    ``utc_s`` [s since 00:00 UTC], ``alt_m`` [m above mean sea level] (nan if empty)."""

    lat: float
    lon: float
    quality: int
    hdop: float
    sats: int
    utc_s: float
    alt_m: float


@dataclass(frozen=True)
class GgaRejection:
    """A line that is not a usable GGA fix, and why (``reason``, one short English phrase)."""

    sentence: str
    reason: str


def nmea_checksum(body: str) -> str:
    """The two-hex-digit XOR checksum of the characters between ``$`` and ``*``."""
    return f"{reduce(xor, body.encode('ascii', 'replace'), 0):02X}"


def _deg_to_nmea(value: float, width: int) -> tuple[str, float]:
    """|value| [deg] as (d)ddmm.mmmmmmm with ``width`` degree digits; returns (text, sign)."""
    a = abs(value)
    deg = int(a)
    minutes = (a - deg) * 60.0
    if round(minutes, 7) >= 60.0:
        deg, minutes = deg + 1, 0.0
    return f"{deg:0{width}d}{minutes:010.7f}", (1.0 if value >= 0 else -1.0)


def format_gga(
    utc_s: float,
    lat: float | None,
    lon: float | None,
    quality: int,
    sats: int = 9,
    hdop: float = 0.9,
    alt_m: float = 650.0,
    talker: str = "GP",
) -> str:
    """A GGA sentence with checksum (no CR/LF). ``lat``/``lon`` [deg]; ``None`` writes the empty
    position fields a receiver sends with ``quality`` 0 (no fix). Minutes carry 7 decimals
    (0.2 mm), enough for RTK."""
    # Round to centiseconds first, so 59.999 s becomes the next minute, never "60.00".
    cs = int(round(utc_s * 100.0)) % 8_640_000
    hh, rem = divmod(cs, 360_000)
    mm, rem = divmod(rem, 6000)
    time_txt = f"{hh:02d}{mm:02d}{rem // 100:02d}.{rem % 100:02d}"
    if lat is None or lon is None:
        pos = ",,,"
        alt_txt = ","
    else:
        lat_txt, lat_sign = _deg_to_nmea(lat, 2)
        lon_txt, lon_sign = _deg_to_nmea(lon, 3)
        pos = f"{lat_txt},{'N' if lat_sign > 0 else 'S'},{lon_txt},{'E' if lon_sign > 0 else 'W'}"
        alt_txt = f"{alt_m:.3f},M"
    body = f"{talker}GGA,{time_txt},{pos},{quality:d},{sats:02d},{hdop:.1f},{alt_txt},0.0,M,,"
    return f"${body}*{nmea_checksum(body)}"


def _utc_seconds(ts: object) -> float:
    if ts is None:
        return float("nan")
    return ts.hour * 3600.0 + ts.minute * 60.0 + ts.second + ts.microsecond * 1e-6


def parse_gga(
    sentence: object, talkers: frozenset[str] = ACCEPTED_TALKERS
) -> GgaFix | GgaRejection:
    """Parse one NMEA line into a ``GgaFix`` or a ``GgaRejection`` with the reason.

    Rejected: non-text input, missing ``$``/checksum (truncated line), bad checksum, a talker
    not in ``talkers``, a sentence type other than GGA, quality 0 (no fix) or unknown, empty or
    malformed position/quality/HDOP fields, latitude/longitude out of range. Never raises.
    """
    if isinstance(sentence, str):
        # The robot loop and the localizer each read every fix of a tick: parse it once.
        return _parse_gga_text(sentence, talkers)
    return _parse_gga(sentence, talkers)


@lru_cache(maxsize=16)
def _parse_gga_text(sentence: str, talkers: frozenset[str]) -> GgaFix | GgaRejection:
    return _parse_gga(sentence, talkers)


def _parse_gga(sentence: object, talkers: frozenset[str]) -> GgaFix | GgaRejection:
    if isinstance(sentence, bytes):
        try:
            sentence = sentence.decode("ascii")
        except UnicodeDecodeError:
            return GgaRejection(repr(sentence)[:120], "not ASCII")
    if not isinstance(sentence, str):
        return GgaRejection(repr(sentence)[:120], "not a string")
    line = sentence.strip()
    if not line.startswith("$"):
        return GgaRejection(line, "no leading '$'")
    star = line.rfind("*")
    if star < 0 or len(line) - star - 1 != 2:
        return GgaRejection(line, "truncated: no checksum")
    body, given = line[1:star], line[star + 1 :].upper()
    computed = nmea_checksum(body)
    if computed != given:
        return GgaRejection(line, f"bad checksum (got {given}, computed {computed})")
    head = body.split(",", 1)[0]
    if len(head) != 5:
        return GgaRejection(line, f"malformed address field {head!r}")
    if head[2:] != "GGA":
        return GgaRejection(line, f"not a GGA sentence ({head[2:]})")
    if head[:2] not in talkers:
        return GgaRejection(line, f"talker {head[:2]!r} not accepted")
    if body.count(",") < 14:
        return GgaRejection(line, "truncated: too few fields")
    try:
        msg = pynmea2.parse(line, check=False)  # checksum verified above
    except (pynmea2.ParseError, ValueError, TypeError, AttributeError) as exc:
        return GgaRejection(line, f"unparseable: {type(exc).__name__}")
    try:
        # GGA data fields (pynmea2's order): 0 time, 1 lat, 2 N/S, 3 lon, 4 E/W, 5 quality,
        # 6 sats, 7 hdop, 8 altitude. Read by index: the attribute lookups cost more than the
        # parse at 10 Hz.
        f = msg.data
        if len(f) < 9:
            return GgaRejection(line, "truncated: too few fields")
        q_txt = f[5].strip()
        if not q_txt:
            return GgaRejection(line, "empty field: fix quality")
        quality = int(q_txt)
        if quality == 0:
            return GgaRejection(line, "no fix (quality 0)")
        if quality not in FIX_QUALITIES:
            return GgaRejection(line, f"unknown fix quality {quality}")
        for i, name in ((1, "lat"), (2, "lat_dir"), (3, "lon"), (4, "lon_dir")):
            if not f[i]:
                return GgaRejection(line, f"empty field: {name}")
        if f[2] not in ("N", "S") or f[4] not in ("E", "W"):
            return GgaRejection(line, "bad hemisphere letter")
        lat_min, lon_min = float(f[1][2:]), float(f[3][3:])
        if lat_min >= 60.0 or lon_min >= 60.0 or lat_min < 0 or lon_min < 0:
            return GgaRejection(line, "minutes out of range")
        lat = int(f[1][:2]) + lat_min / 60.0
        lon = int(f[3][:3]) + lon_min / 60.0
        lat = -lat if f[2] == "S" else lat
        lon = -lon if f[4] == "W" else lon
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return GgaRejection(line, "latitude/longitude out of range")
        if not f[7]:
            return GgaRejection(line, "empty field: hdop")
        hdop = float(f[7])
        if not hdop > 0.0:
            return GgaRejection(line, f"hdop must be > 0, got {hdop}")
        sats = int(f[6]) if f[6] else 0
        alt = float(f[8]) if f[8] else float("nan")
        utc = _utc_seconds(msg.timestamp) if f[0] else float("nan")
    except (ValueError, TypeError, AttributeError, IndexError) as exc:
        return GgaRejection(line, f"malformed field: {type(exc).__name__}")
    return GgaFix(lat, lon, quality, hdop, sats, utc, alt)
