"""Parsing of setpoint and move requests (lau_platform.transport.requests)."""

from __future__ import annotations

import pytest

from lau_platform.errors import FrameError
from lau_platform.transport.requests import (
    parse_length_mm,
    parse_move_request,
    parse_setpoint_request,
)


@pytest.mark.parametrize(
    ("payload", "expected_mm"),
    [(b'{"r_mm": 2.555}', 2.555), (b'{"to": "2.555mm"}', 2.555), (b'{"to": "2555 um"}', 2.555),
     (b'{"to": "100nm"}', 1e-4)],
)
def test_setpoint_requests_parse(payload: bytes, expected_mm: float) -> None:
    assert parse_setpoint_request(payload) == pytest.approx(expected_mm, rel=1e-12)


@pytest.mark.parametrize(
    "payload",
    [b"2.555mm", b"\xff\xfe", b"[1, 2]", b'{"to": "fast"}', b'{"r_mm": NaN}', b"",
     b'{"r_mm": 1, "to": "1mm"}', b'{"r_mm": true}'],
)
def test_malformed_setpoint_requests_are_refused(payload: bytes) -> None:
    with pytest.raises(FrameError, match="expected"):
        parse_setpoint_request(payload)


def test_length_units() -> None:
    assert parse_length_mm("1e-3 m") == pytest.approx(1.0)
    with pytest.raises(FrameError):
        parse_length_mm("2.5 inch")


def test_move_requests_parse_units_and_refuse_malformed_ones() -> None:
    assert parse_move_request(b'{"z": "2.5mm", "rx": "20urad"}') == \
        {"z": pytest.approx(2.5e-3), "rx": pytest.approx(20e-6)}
    assert parse_move_request(b'{"z": 2.5, "ry": "-0.01 mrad"}') == \
        {"z": pytest.approx(2.5e-3), "ry": pytest.approx(-1e-5)}
    assert parse_move_request(b'{"z_m": 0.0025, "rx_rad": 2e-05}') == {"z": 0.0025,
                                                                        "rx": 2e-05}
    for bad, reason in ((b"{}", "one or more of"), (b'{"x": 1}', "one or more of"),
                        (b'{"rx": "20 degrees"}', "expected an angle"),
                        (b'{"z": "2.5 furlongs"}', "expected a length"),
                        (b'{"z": "2.5mm", "z_m": 0.0025}', "given twice"),
                        (b'{"z_m": "0.0025"}', "finite number"), (b"[1]", "JSON object"),
                        (b'{"rx": true}', "expected an angle")):
        with pytest.raises(FrameError, match=reason):
            parse_move_request(bad)
