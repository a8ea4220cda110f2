"""The Flight model: cleaning, interpolation (yaw on the circle), UTC offset, summary."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from tarspot.errors import MissingDataError
from tarspot.flight import SCHEMAS, Flight, FlightMeta, estimate_utc_offset
from tarspot.geo.earth import Origin, ned_to_geodetic
from tarspot.logs.synth import demo_flight


def test_build_cleans_and_counts() -> None:
    att = pd.DataFrame(
        {
            "t_s": [0.0, 2.0, 1.0, 1.0, np.nan, 3.0],
            "roll_rad": [0, 2, 1, 9, 5, 3.0],
            "pitch_rad": 0.0,
            "yaw_rad": 0.0,
        }
    )
    f = Flight.build(attitude=att)
    assert f.attitude["t_s"].tolist() == [0.0, 1.0, 2.0, 3.0]
    assert f.attitude["roll_rad"].tolist() == [0.0, 1.0, 2.0, 3.0]  # first of the duplicates kept
    assert f.meta.dropped == {"attitude": 2}
    assert list(f.position.columns) == ["t_s", *SCHEMAS["position"]]
    with pytest.raises(ValueError, match="unknown streams"):
        Flight.build(wind=att)


def test_at_interpolates_yaw_on_the_circle_and_steps_integers() -> None:
    att = pd.DataFrame(
        {
            "t_s": [0.0, 1.0],
            "roll_rad": [0.0, 1.0],
            "pitch_rad": 0.0,
            "yaw_rad": np.radians([179.0, -179.0]),
        }
    )
    gps = pd.DataFrame(
        {
            "t_s": [0.0, 1.0],
            "lat_deg": 0.0,
            "lon_deg": 0.0,
            "alt_m": 0.0,
            "fix_type": [2.0, 3.0],
            "satellites": [5.0, 9.0],
            "hdop": 1.0,
            "speed_m_s": 0.0,
            "utc_s": np.nan,
        }
    )
    f = Flight.build(attitude=att, gps=gps)
    r = f.at("attitude", [0.5, 0.25, 2.0])
    assert abs(abs(np.degrees(r["yaw_rad"].iloc[0])) - 180.0) < 1e-9
    assert np.degrees(r["yaw_rad"].iloc[1]) == pytest.approx(179.5)
    assert r["roll_rad"].iloc[1] == pytest.approx(0.25)
    assert np.isnan(r["roll_rad"].iloc[2])  # outside the span
    g = f.at("gps", [0.9])
    assert g["fix_type"].iloc[0] == 2.0 and g["satellites"].iloc[0] == 5.0


def test_at_keeps_uncontrolled_setpoint_axes_nan() -> None:
    sp = pd.DataFrame(
        {
            "t_s": [0.0, 1.0, 2.0, 3.0],
            "north_m": [0, 1, 2, 3.0],
            "east_m": 0.0,
            "down_m": [np.nan, np.nan, -5.0, -5.0],
            "yaw_rad": np.nan,
        }
    )
    f = Flight.build(setpoints=sp)
    r = f.at("setpoints", [0.5, 2.5])
    assert np.isnan(r["down_m"].iloc[0]) and r["down_m"].iloc[1] == -5.0
    assert r["north_m"].tolist() == [0.5, 2.5]


def test_utc_offset_is_robust() -> None:
    t = np.arange(10.0)
    utc = 1.7e9 + t + 100.0
    utc[0] = np.nan  # no time lock yet
    utc[3] += 3600  # one bad fix
    gps = pd.DataFrame({"t_s": t, "utc_s": utc, "fix_type": [0, 3, 3, 3, 3, 3, 3, 1, 3, 3.0]})
    assert estimate_utc_offset(gps) == pytest.approx(1.7e9 + 100.0)
    assert estimate_utc_offset(gps.assign(fix_type=0.0)) is None
    assert estimate_utc_offset(gps.assign(utc_s=100.0)) is None  # implausible (1970)


def test_local_global_use_origin_projection() -> None:
    f = demo_flight(5.0, autopilot="px4")
    lat, lon, alt = f.local_to_global(120.0, -40.0, -12.0)
    exp = ned_to_geodetic(120.0, -40.0, -12.0, f.origin)
    assert (lat, lon, alt) == pytest.approx(exp)
    n, e, d = f.global_to_local(lat, lon, alt)
    assert (float(n), float(e), float(d)) == pytest.approx((120.0, -40.0, -12.0), abs=1e-6)
    bare = f.replace(origin=None)
    with pytest.raises(MissingDataError):
        bare.local_to_global(0, 0, 0)


def test_demo_flight_global_position_is_projected_position() -> None:
    f = demo_flight(10.0, autopilot="ardupilot")
    lat, lon, alt = f.local_to_global(
        f.position["north_m"], f.position["east_m"], f.position["down_m"]
    )
    np.testing.assert_allclose(lat, f.global_position["lat_deg"], atol=1e-12)
    np.testing.assert_allclose(alt, f.global_position["alt_m"], atol=1e-9)
    assert f.utc_offset_s == pytest.approx(1_752_000_000.0)


def test_summary_is_json_and_utc_zero_offset_kept() -> None:
    f = demo_flight(6.0)
    s = f.summary()
    json.dumps(s)
    assert s["streams"]["position"]["rate_hz"] == pytest.approx(50.0)
    assert s["gps_quality"]["fix3d_fraction"] == pytest.approx(27 / 30)
    assert s["has_setpoints"] and s["has_triggers"]
    g = f.replace(utc_offset_s=0.0)
    assert g.summary()["start_utc"] == "1970-01-01T00:00:01Z"
    empty = Flight.build(meta=FlightMeta(format="x"))
    assert empty.summary()["start_utc"] is None and empty.duration_s == 0.0


def test_nearest_dt() -> None:
    f = Flight.build(triggers=pd.DataFrame({"t_s": [1.0, 3.0], "seq": [0, 1.0]}))
    np.testing.assert_allclose(
        f.nearest_dt("triggers", [0.0, 1.5, 2.9, 10.0]), [1.0, 0.5, 0.1, 7.0]
    )
    assert Origin(1, 2, 3).projection == "wgs84"
