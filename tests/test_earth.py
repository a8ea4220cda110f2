"""NED <-> WGS 84 with each autopilot's own projection: round trips and the published formulas."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tarspot.geo.earth import (
    LATLON_TO_M,
    PX4_EARTH_RADIUS_M,
    Origin,
    ecef_to_geodetic,
    geodetic_to_ecef,
    geodetic_to_ned,
    metres_per_degree,
    ned_to_geodetic,
)

lat0s = st.floats(-80.0, 80.0)
lon0s = st.floats(-180.0, 179.999)
offsets = st.floats(-5000.0, 5000.0)
downs = st.floats(-500.0, 100.0)
projections = st.sampled_from(["ardupilot", "px4", "wgs84"])


@settings(max_examples=300, deadline=None)
@given(lat0s, lon0s, st.floats(-100, 3000), offsets, offsets, downs, projections)
def test_ned_round_trip_below_1mm(lat0, lon0, alt0, n, e, d, proj) -> None:
    o = Origin(lat0, lon0, alt0, proj)
    lat, lon, alt = ned_to_geodetic(n, e, d, o)
    n2, e2, d2 = geodetic_to_ned(lat, lon, alt, o)
    assert abs(n2 - n) < 1e-3 and abs(e2 - e) < 1e-3 and abs(d2 - d) < 1e-3


@settings(max_examples=100, deadline=None)
@given(lat0s, lon0s, st.floats(-0.04, 0.04), st.floats(-0.04, 0.04), projections)
def test_geodetic_round_trip(lat0, lon0, dlat, dlon, proj) -> None:
    o = Origin(lat0, lon0, 200.0, proj)
    lat, lon = lat0 + dlat, ((lon0 + dlon + 180) % 360) - 180
    n, e, d = geodetic_to_ned(lat, lon, 250.0, o)
    lat2, lon2, alt2 = ned_to_geodetic(n, e, d, o)
    assert lat2 == pytest.approx(lat, abs=1e-10)
    assert ((lon2 - lon + 180) % 360) - 180 == pytest.approx(0.0, abs=1e-10)
    assert alt2 == pytest.approx(250.0, abs=1e-4)


def test_ardupilot_constant_is_its_earth_radius() -> None:
    # AP_Common/Location.h: LOCATION_SCALING_FACTOR = RADIUS_OF_EARTH * 2 pi / 360 * 1e-7, R = 6378100 m
    assert LATLON_TO_M == pytest.approx(6378100.0 * 2 * math.pi / 360.0 * 1e-7, rel=1e-15)
    o = Origin(-35.363262, 149.165237, 584.0, "ardupilot")
    lat, lon, _ = ned_to_geodetic(LATLON_TO_M, 0.0, 0.0, o)  # one scaling unit north = 1e-7 deg
    assert (lat - o.lat_deg) * 1e7 == pytest.approx(1.0, abs=1e-6)


def test_ardupilot_offset_matches_location_offset() -> None:
    """Independent transcription of Location::offset_latlng (mid-latitude longitude scale)."""
    o = Origin(47.3977419, 8.5455938, 488.0, "ardupilot")
    lat_i, lng_i = o.lat_deg * 1e7, o.lon_deg * 1e7
    for north, east in [(146.0, -37.5), (-900.0, 1200.0), (3.0, 0.25)]:
        dlat = north / LATLON_TO_M
        scale = max(math.cos(math.radians((lat_i + dlat / 2) * 1e-7)), 0.01)
        dlng = east / LATLON_TO_M / scale
        lat, lon, alt = ned_to_geodetic(north, east, -10.0, o)
        assert lat * 1e7 == pytest.approx(lat_i + dlat, abs=1e-6)
        assert lon * 1e7 == pytest.approx(lng_i + dlng, abs=1e-6)
        assert alt == pytest.approx(498.0)


@settings(max_examples=100, deadline=None)
@given(lat0s, lon0s, st.floats(1.0, 5000.0), st.floats(-math.pi, math.pi))
def test_px4_aeqd_preserves_distance_and_azimuth(lat0, lon0, dist, az) -> None:
    """Azimuthal equidistant on the R = 6 371 000 m sphere: great-circle distance and bearing from
    the origin equal the local vector's length and direction."""
    o = Origin(lat0, lon0, 0.0, "px4")
    n, e = dist * math.cos(az), dist * math.sin(az)
    lat, lon, _ = ned_to_geodetic(n, e, 0.0, o)
    p1, p2 = math.radians(lat0), math.radians(float(lat))
    dl = math.radians(float(lon) - lon0)
    hav = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    gc = 2 * PX4_EARTH_RADIUS_M * math.asin(math.sqrt(hav))
    assert gc == pytest.approx(dist, rel=1e-9, abs=1e-6)
    bearing = math.atan2(
        math.sin(dl) * math.cos(p2),
        math.cos(p1) * math.sin(p2) - math.sin(p1) * math.cos(p2) * math.cos(dl),
    )
    assert ((bearing - az + math.pi) % (2 * math.pi)) - math.pi == pytest.approx(0.0, abs=1e-7)


def test_projections_differ_as_documented() -> None:
    """At 500 m the autopilot projections disagree with exact WGS 84 by decimetres to metres
    (notes/logs.md section 6): the reason tarspot uses each autopilot's own."""
    base = dict(lat_deg=40.0, lon_deg=-88.0, alt_m=200.0)
    res = {}
    for proj in ("ardupilot", "px4", "wgs84"):
        res[proj] = np.array(
            ned_to_geodetic(353.6, 353.6, 0.0, Origin(**base, projection=proj))[:2]
        )
    m_lat, m_lon = metres_per_degree(40.0)
    for proj in ("ardupilot", "px4"):
        dn = (res[proj][0] - res["wgs84"][0]) * m_lat
        de = (res[proj][1] - res["wgs84"][1]) * m_lon
        assert 0.01 < math.hypot(dn, de) < 5.0


def test_ecef_round_trip() -> None:
    lat = np.array([0.0, 45.0, -89.0, 60.5])
    lon = np.array([0.0, 90.0, 179.0, -120.25])
    h = np.array([0.0, 1000.0, -50.0, 8848.0])
    lat2, lon2, h2 = ecef_to_geodetic(*geodetic_to_ecef(lat, lon, h))
    np.testing.assert_allclose(lat2, lat, atol=1e-10)
    np.testing.assert_allclose(lon2, lon, atol=1e-10)
    np.testing.assert_allclose(h2, h, atol=1e-6)


def test_wgs84_small_offsets_match_metres_per_degree() -> None:
    o = Origin(40.0, -88.0, 0.0, "wgs84")  # on the ellipsoid (200 m up scales by 3e-5)
    lat, lon, _ = ned_to_geodetic(1.0, 1.0, 0.0, o)
    m_lat, m_lon = metres_per_degree(40.0)
    assert (lat - 40.0) * m_lat == pytest.approx(1.0, rel=1e-6)
    assert (lon + 88.0) * m_lon == pytest.approx(1.0, rel=1e-6)


def test_vectorised_and_unknown_projection() -> None:
    o = Origin(10.0, 20.0, 30.0, "px4")
    n = np.linspace(-100, 100, 7)
    lat, lon, alt = ned_to_geodetic(n, 0.0, 5.0, o)
    assert lat.shape == (7,) and np.all(np.diff(lat) > 0) and np.allclose(alt, 25.0)
    with pytest.raises(ValueError, match="projection"):
        ned_to_geodetic(0, 0, 0, Origin(0, 0, 0, "utm"))  # type: ignore[arg-type]
