"""NMEA GGA: real sentences parse; garbage is rejected with a reason; nothing raises."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.geo import Datum
from robot_server.localization.nmea import GgaFix, GgaRejection, format_gga, parse_gga

# The classic example sentence of the NMEA 0183 documentation (checksum 47).
CLASSIC = "$GPGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,*47"


def test_classic_sentence() -> None:
    fix = parse_gga(CLASSIC)
    assert isinstance(fix, GgaFix)
    assert fix.lat == pytest.approx(48 + 7.038 / 60)
    assert fix.lon == pytest.approx(11 + 31.0 / 60)
    assert (fix.quality, fix.sats, fix.hdop) == (1, 8, 0.9)
    assert fix.utc_s == pytest.approx(12 * 3600 + 35 * 60 + 19)
    assert fix.alt_m == pytest.approx(545.4)


def test_written_rtk_sentence_round_trips_below_1mm(datum: Datum) -> None:
    lat, lon = datum.local_to_latlon(12.3456, -7.8912)
    s = format_gga(36000.5, lat, lon, 4, sats=11, hdop=0.8)
    assert s.startswith("$GPGGA,100000.50,") and s[-3] == "*"
    fix = parse_gga(s)
    assert isinstance(fix, GgaFix) and fix.quality == 4 and fix.sats == 11
    x, y = datum.latlon_to_local(fix.lat, fix.lon)
    assert abs(x - 12.3456) < 1e-3 and abs(y + 7.8912) < 1e-3


@pytest.mark.parametrize("utc", [59.999, 3599.996, 86399.999, 0.004])
def test_written_time_never_has_60_seconds(utc: float) -> None:
    fix = parse_gga(format_gga(utc, 40.3, -3.48, 4))
    assert isinstance(fix, GgaFix)
    assert fix.utc_s == pytest.approx(round(utc, 2) % 86400, abs=1e-6)


@pytest.mark.parametrize(
    "line, reason",
    [
        (CLASSIC.replace("*47", "*48"), "bad checksum"),
        (CLASSIC[:40], "truncated"),
        (CLASSIC[:-1], "truncated"),
        (CLASSIC[1:], "no leading"),
        ("", "no leading"),
        ("$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A", "not a GGA"),
        (format_gga(1.0, 40.3, -3.5, 4, talker="GN").replace("$GN", "$GL"), "checksum"),
        (format_gga(1.0, None, None, 0), "no fix"),
        (format_gga(1.0, None, None, 4), "empty field"),
        (b"\xff\xfe", "not ASCII"),
        (None, "not a string"),
    ],
)
def test_bad_sentences_are_rejected_with_a_reason(line: object, reason: str) -> None:
    r = parse_gga(line)
    assert isinstance(r, GgaRejection)
    assert reason in r.reason


def test_wrong_talker_with_valid_checksum() -> None:
    from robot_server.localization.nmea import nmea_checksum

    body = "GLGGA,123519,4807.038,N,01131.000,E,1,08,0.9,545.4,M,46.9,M,,"
    r = parse_gga(f"${body}*{nmea_checksum(body)}")
    assert isinstance(r, GgaRejection) and "talker" in r.reason
    assert isinstance(parse_gga(f"${body}*{nmea_checksum(body)}", talkers=frozenset({"GL"})),
                      GgaFix)


def test_empty_hdop_and_quality_fields() -> None:
    from robot_server.localization.nmea import nmea_checksum

    for body, why in [
        ("GPGGA,123519,4807.038,N,01131.000,E,4,08,,545.4,M,46.9,M,,", "hdop"),
        ("GPGGA,123519,4807.038,N,01131.000,E,,08,0.9,545.4,M,46.9,M,,", "quality"),
        ("GPGGA,123519,4807.038,N,,E,4,08,0.9,545.4,M,46.9,M,,", "lon"),
        ("GPGGA,123519,4807.038,X,01131.000,E,4,08,0.9,545.4,M,46.9,M,,", "hemisphere"),
        ("GPGGA,123519,4807.038,N,01131.000,E,9,08,0.9,545.4,M,46.9,M,,", "unknown fix quality"),
    ]:
        r = parse_gga(f"${body}*{nmea_checksum(body)}")
        assert isinstance(r, GgaRejection) and why in r.reason, (body, r)


@settings(max_examples=400, deadline=None)
@given(st.text(max_size=120))
def test_fuzz_arbitrary_text_never_raises(text: str) -> None:
    assert isinstance(parse_gga(text), GgaFix | GgaRejection)


@settings(max_examples=400, deadline=None)
@given(st.integers(0, 200), st.characters(min_codepoint=32, max_codepoint=126), st.booleans())
def test_fuzz_mutated_sentences_never_raise(pos: int, ch: str, recompute: bool) -> None:
    from robot_server.localization.nmea import nmea_checksum

    s = format_gga(36000.0, 40.3, -3.48, 4)
    body = s[1 : s.rindex("*")]
    i = pos % len(body)
    body = body[:i] + ch + body[i + 1 :]
    line = f"${body}*{nmea_checksum(body)}" if recompute else f"${body}*{s[-2:]}"
    assert isinstance(parse_gga(line), GgaFix | GgaRejection)
