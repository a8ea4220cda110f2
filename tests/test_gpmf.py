"""GPMF parsing against payloads built byte by byte here (independent of the project's writer)."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tarspot.errors import FormatError
from tarspot.video.gpmf import Payload, parse_gpsu, parse_payload, parse_telemetry

# ----------------------------------------------------------------------------- KLV helpers
_FMT = {
    "b": "b",
    "B": "B",
    "s": "h",
    "S": "H",
    "l": "i",
    "L": "I",
    "f": "f",
    "d": "d",
    "j": "q",
    "J": "Q",
}


def klv(key: str, type_char: str, size: int, repeat: int, data: bytes) -> bytes:
    assert len(data) == size * repeat
    pad = (-len(data)) % 4
    return (
        key.encode()
        + struct.pack(">cBH", type_char.encode("latin-1"), size, repeat)
        + data
        + b"\0" * pad
    )


def num(key: str, type_char: str, values) -> bytes:
    a = np.atleast_2d(np.asarray(values))
    n, per = a.shape
    fmt = ">" + _FMT[type_char] * per
    data = b"".join(struct.pack(fmt, *row) for row in a.tolist())
    return klv(key, type_char, struct.calcsize(fmt), n, data)


def text(key: str, s: str) -> bytes:
    return klv(key, "c", 1, len(s), s.encode("latin-1"))


def nest(key: str, *children: bytes) -> bytes:
    body = b"".join(children)
    return klv(key, "\0", 1, len(body), body)


def gyro_strm(
    raw: np.ndarray, *, stmp_us: int | None, tsmp: int | None, scal=100, orin=None, timo=None
) -> bytes:
    parts = []
    if stmp_us is not None:
        parts.append(num("STMP", "J", [stmp_us]))
    if tsmp is not None:
        parts.append(num("TSMP", "L", [tsmp]))
    parts.append(text("STNM", "Gyroscope"))
    if orin:
        parts.append(text("ORIN", orin))
    if timo is not None:
        parts.append(num("TIMO", "f", [timo]))
    parts.append(num("SCAL", "s", [scal]))
    parts.append(num("GYRO", "s", np.asarray(raw, dtype=int)))
    return nest("STRM", *parts)


def devc(*streams: bytes, dvid: int = 1, name: str = "HERO8 Black") -> bytes:
    return nest("DEVC", num("DVID", "L", [dvid]), text("DVNM", name), *streams)


# ----------------------------------------------------------------------------- KLV walk
def test_header_nesting_padding_and_types() -> None:
    buf = devc(
        nest(
            "STRM", text("STNM", "odd"), num("ABCD", "b", [[1, -2, 3]]), num("QQQQ", "S", [7, 8, 9])
        ),
    )
    top = parse_payload(buf)
    assert [k.key for k in top] == ["DEVC"]
    dev = top[0]
    assert [k.key for k in dev.children] == ["DVID", "DVNM", "STRM"]
    strm = dev.find("STRM")
    assert strm is not None
    stnm, abcd, qqqq = strm.children
    assert stnm.text() == "odd"
    # 3 bytes of data are padded to 4: the next entry still parses
    assert abcd.values().tolist() == [[1.0, -2.0, 3.0]]
    assert qqqq.values().reshape(-1).tolist() == [7.0, 8.0, 9.0]


def test_fixed_point_and_utc_and_fourcc_types() -> None:
    q = klv("QFIX", "q", 4, 2, struct.pack(">ii", 65536 * 3 + 32768, -65536))
    big_q = klv("QBIG", "Q", 8, 1, struct.pack(">q", 2**32 * 5 + 2**31))
    u = klv("GPSU", "U", 16, 1, b"230815143005.250")
    f = klv("TYPE", "F", 4, 2, b"GYROACCL")
    klvs = parse_payload(q + big_q + u + f)
    assert klvs[0].values().reshape(-1).tolist() == [3.5, -1.0]
    assert klvs[1].values().reshape(-1).tolist() == [5.5]
    assert klvs[2].values() == ["230815143005.250"]
    assert klvs[3].values() == ["GYRO", "ACCL"]


def test_complex_type_uses_type_string() -> None:
    rec = (
        struct.pack(">ihB", 123456, -7, 9) + b"\0"
    )  # l s B + pad byte declared via 'x'? no: size 7
    rec = struct.pack(">ihB", 123456, -7, 9)
    strm = nest("STRM", text("TYPE", "lsB"), klv("CMPX", "?", 7, 2, rec + rec))
    k = parse_payload(strm)[0].children[1]
    assert k.values("lsB").tolist() == [[123456.0, -7.0, 9.0]] * 2
    with pytest.raises(FormatError):
        k.values("ll")  # 8 bytes != struct size 7


def test_truncated_payload_strict_and_lenient() -> None:
    good = devc(gyro_strm(np.ones((10, 3)), stmp_us=0, tsmp=10))
    cut = good[: len(good) - 13]
    with pytest.raises(FormatError, match="truncated"):
        parse_payload(cut, strict=True)
    assert parse_payload(cut, strict=False) == []  # the DEVC itself is incomplete


def test_invalid_fourcc() -> None:
    bad = b"\xff\xfe\x00\x01" + struct.pack(">cBH", b"L", 4, 1) + b"\0" * 4
    with pytest.raises(FormatError, match="FourCC"):
        parse_payload(bad)
    assert parse_payload(num("DVID", "L", [1]) + bad, strict=False)[0].key == "DVID"


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_arbitrary_bytes_never_crash(data: bytes) -> None:
    try:
        parse_payload(data, strict=True)
    except FormatError:
        pass
    parse_payload(data, strict=False)
    # telemetry on garbage: None or a Telemetry, never an exception
    parse_telemetry([Payload(data, 0.0, 1.0)])


# ----------------------------------------------------------------------------- GPSU
@pytest.mark.parametrize(
    ("s", "expected"),
    [
        ("230815143005.250", 1692109805.25),
        ("000101000000.000", 946684800.0),
        ("230815143005", 1692109805.0),
        ("5509100082240400", None),  # garbage seen in the wild (gpmf-parser#162)
        ("231315143005.250", None),  # month 13
        ("23081514300x.250", None),
        ("", None),
    ],
)
def test_parse_gpsu(s: str, expected: float | None) -> None:
    got = parse_gpsu(s)
    if expected is None:
        assert got is None
    else:
        assert got == pytest.approx(expected, abs=1e-6)


# ----------------------------------------------------------------------------- timing
def _payloads(chunks: list[bytes], dur: float = 1.001, t0: float = 0.0) -> list[Payload]:
    return [Payload(c, t0 + i * dur, t0 + (i + 1) * dur) for i, c in enumerate(chunks)]


def test_stmp_timing_anchored_on_shutter() -> None:
    rate = 197.455  # a real camera's measured gyro rate, not the nominal 200 Hz
    fps = 30000 / 1001
    n_per = [198, 197, 198]
    chunks = []
    i = 0
    k = 0
    for n in n_per:
        t_first = 0.0042 + i / rate  # gyro starts 4.2 ms after the first exposure
        frames = np.arange(k, k + 30)
        shut = nest(
            "STRM",
            num("STMP", "J", [round(frames[0] / fps * 1e6)]),
            num("TSMP", "L", [k + 30]),
            num("SHUT", "f", np.full((30, 1), 1 / 240)),
        )
        raw = np.tile([[100, 200, -300]], (n, 1))
        chunks.append(
            devc(gyro_strm(raw, stmp_us=round(t_first * 1e6), tsmp=i + n, orin="XYZ"), shut)
        )
        i += n
        k += 30
    tel = parse_telemetry(_payloads(chunks))
    assert tel is not None
    t = tel.gyro["t_s"].to_numpy()
    expect = 0.0042 + np.arange(sum(n_per)) / rate
    assert np.max(np.abs(t - expect)) < 2e-6
    assert tel.streams["HERO8 Black/GYRO"].timing == "STMP"
    assert tel.streams["HERO8 Black/GYRO"].rate_hz == pytest.approx(rate, rel=1e-5)
    assert tel.gyro[["x_rad_s", "y_rad_s", "z_rad_s"]].iloc[0].tolist() == [1.0, 2.0, -3.0]
    np.testing.assert_allclose(tel.shutter["t_s"].to_numpy()[:3], np.arange(3) / fps, atol=2e-6)
    assert tel.shutter["exposure_s"].iloc[0] == pytest.approx(1 / 240)


def test_tsmp_least_squares_without_stmp() -> None:
    # 200.6 Hz sensor delivering jittery counts per 1.001 s payload: 201, 200, 202, 199, 201 ...
    rate = 200.6
    dur = 1.001
    ends = np.arange(1, 11) * dur
    cum = np.floor(ends * rate).astype(int) + 1  # samples at i / rate with t <= payload end
    counts = np.diff(np.concatenate([[0], cum]))
    chunks = [
        devc(gyro_strm(np.zeros((n, 3)), stmp_us=None, tsmp=int(c))) for n, c in zip(counts, cum)
    ]
    tel = parse_telemetry(_payloads(chunks, dur))
    assert tel is not None
    t = tel.gyro["t_s"].to_numpy()
    true = np.arange(cum[-1]) / rate  # sample i captured at i / rate
    assert len(t) == cum[-1]
    assert np.max(np.abs(t - true)) < 0.75 / rate  # within a sample period
    assert tel.streams["HERO8 Black/GYRO"].timing == "TSMP"
    assert tel.streams["HERO8 Black/GYRO"].rate_hz == pytest.approx(rate, rel=2e-3)


def test_timo_is_subtracted() -> None:
    chunks = [
        devc(gyro_strm(np.zeros((100, 3)), stmp_us=None, tsmp=100 * (i + 1), timo=0.25))
        for i in range(4)
    ]
    base = parse_telemetry(
        _payloads(
            [
                devc(gyro_strm(np.zeros((100, 3)), stmp_us=None, tsmp=100 * (i + 1)))
                for i in range(4)
            ],
            1.0,
        )
    )
    tel = parse_telemetry(_payloads(chunks, 1.0))
    assert tel is not None and base is not None
    np.testing.assert_allclose(base.gyro["t_s"] - tel.gyro["t_s"], 0.25, atol=1e-9)


# ----------------------------------------------------------------------------- values
@pytest.mark.parametrize(
    ("orin", "stored", "xyz"),
    [
        ("XYZ", [1, 2, 3], [1, 2, 3]),
        ("YxZ", [1, 2, 3], [-2, 1, 3]),  # HERO6+: channels Y, -X, Z
        ("ZXY", [1, 2, 3], [2, 3, 1]),  # HERO5 order
        ("XzY", [1, 2, 3], [1, 3, -2]),  # a GoPro MAX
    ],
)
def test_orin_axis_mapping(orin: str, stored: list[int], xyz: list[int]) -> None:
    raw = np.array([stored]) * 10
    tel = parse_telemetry(_payloads([devc(gyro_strm(raw, stmp_us=0, tsmp=1, scal=10, orin=orin))]))
    assert tel is not None
    assert tel.gyro[["x_rad_s", "y_rad_s", "z_rad_s"]].iloc[0].tolist() == xyz


def test_mtrx_then_orio_labels() -> None:
    m = np.array([[0, 1, 0], [1, 0, 0], [0, 0, -1]], dtype=float)  # swap first two, negate third
    strm = nest(
        "STRM",
        num("STMP", "J", [0]),
        text("ORIN", "ZXY"),
        text("ORIO", "XYZ"),
        num("MTRX", "f", m.reshape(1, 9)),
        num("SCAL", "s", [1]),
        num("ACCL", "s", [[1, 2, 3]]),
    )
    tel = parse_telemetry(_payloads([devc(strm)]))
    assert tel is not None
    assert tel.accl[["x_m_s2", "y_m_s2", "z_m_s2"]].iloc[0].tolist() == [2.0, 1.0, -3.0]


def test_default_axis_order_by_model() -> None:
    raw = np.array([[1, 2, 3]])
    h5 = parse_telemetry(
        _payloads([devc(gyro_strm(raw, stmp_us=0, tsmp=1, scal=1), name="HERO5 Black")])
    )
    h8 = parse_telemetry(_payloads([devc(gyro_strm(raw, stmp_us=0, tsmp=1, scal=1))]))
    assert h5 is not None and h8 is not None
    assert h5.gyro[["x_rad_s", "y_rad_s", "z_rad_s"]].iloc[0].tolist() == [2, 3, 1]  # Z,X,Y
    assert h8.gyro[["x_rad_s", "y_rad_s", "z_rad_s"]].iloc[0].tolist() == [-2, 1, 3]  # Y,-X,Z


def _gps_strm(rows, *, fix: int, dop100: int, gpsu: bytes, stmp_us: int, tsmp: int) -> bytes:
    scal = [10_000_000, 10_000_000, 1000, 1000, 100]
    raw = np.rint(np.asarray(rows) * np.asarray(scal)).astype(int)
    return nest(
        "STRM",
        num("STMP", "J", [stmp_us]),
        num("TSMP", "L", [tsmp]),
        num("GPSF", "L", [fix]),
        klv("GPSU", "U", 16, 1, gpsu),
        num("GPSP", "S", [dop100]),
        num("SCAL", "l", [scal]),
        num("GPS5", "l", raw),
    )


def test_gps5_with_scal_fix_dop_and_gpsu() -> None:
    rows = [[38.6312345, -90.4123456, 187.25, 4.5, 4.6]] * 18
    stamps = [
        b"230815143004.100",
        b"230815143006.101",
        b"230815143007.102",
        b"5509100082240400",
        b"230815143009.104",
    ]
    chunks = []
    for i, s in enumerate(stamps):
        fix = 0 if i == 4 else 3
        chunks.append(devc(_gps_strm(rows, fix=fix, dop100=9999 if fix == 0 else 150, gpsu=s,
                                     stmp_us=round((i * 1.001 + 0.02) * 1e6), tsmp=18 * (i + 1))))  # fmt: skip
    tel = parse_telemetry(_payloads(chunks))
    assert tel is not None
    g = tel.gps
    assert len(g) == 90
    assert g["lat_deg"].iloc[0] == pytest.approx(38.6312345, abs=1e-9)
    assert g["lon_deg"].iloc[0] == pytest.approx(-90.4123456, abs=1e-9)
    assert g["alt_m"].iloc[0] == pytest.approx(187.25)
    assert g["speed3d_m_s"].iloc[0] == pytest.approx(4.6)
    assert g["dop"].iloc[0] == pytest.approx(1.5)
    assert (g["fix"].to_numpy()[-18:] == 0).all()
    assert tel.gps_lock_fraction == pytest.approx(0.8)
    # garbage GPSU dropped with a warning; the rest one row per payload at its first GPS sample
    u = tel.gpsu
    assert len(u) == 4
    assert any("invalid GPSU" in w for w in tel.warnings)
    # no SHUT to anchor the camera clock: the earliest STMP is the first payload's start
    assert u["t_s"].iloc[1] == pytest.approx(1.001, abs=1e-6)
    assert u["utc_s"].iloc[1] == pytest.approx(parse_gpsu("230815143006.101"))
    assert u["fix"].tolist() == [3, 3, 3, 0]


def test_gps9_per_sample_time() -> None:
    # lat, lon, alt, 2D, 3D, days since 2000, s since midnight, DOP, fix
    days = 8627
    secs = 52205.5
    spec = "lllllllSS"
    scal = [10_000_000, 10_000_000, 1000, 1000, 100, 1, 1000, 100, 1]
    rows = []
    for j in range(10):
        vals = [45.1, 7.6, 300.0, 2.0, 2.1, days, secs + j * 0.1, 1.2, 3]
        rows.append(struct.pack(">7i2H", *[int(round(v * s)) for v, s in zip(vals, scal)]))
    strm = nest("STRM", num("STMP", "J", [0]), num("TSMP", "L", [10]), text("TYPE", spec),
                num("SCAL", "l", [scal]), klv("GPS9", "?", 32, 10, b"".join(rows)))  # fmt: skip
    tel = parse_telemetry(
        _payloads(
            [devc(strm), devc(strm.replace(struct.pack(">Q", 0), struct.pack(">Q", 1_001_000)))]
        )
    )
    assert tel is not None
    g = tel.gps
    assert g["lat_deg"].iloc[0] == pytest.approx(45.1)
    assert g["fix"].iloc[0] == 3
    assert g["dop"].iloc[0] == pytest.approx(1.2)
    utc0 = 946684800 + days * 86400 + secs
    assert g["utc_s"].iloc[3] == pytest.approx(utc0 + 0.3, abs=1e-6)
    assert len(tel.gpsu) >= 1 and tel.gpsu["utc_s"].iloc[0] == pytest.approx(utc0, abs=1e-6)


def test_multiple_devices_and_other_streams() -> None:
    cam = devc(
        gyro_strm(np.zeros((5, 3)), stmp_us=0, tsmp=5),
        nest("STRM", num("STMP", "J", [0]), num("ISOE", "S", [[100], [200]])),
        nest(
            "STRM",
            num("STMP", "J", [0]),
            num("SCAL", "s", [32767]),
            num("CORI", "s", [[32767, 0, 0, 0], [0, 32767, 0, 0]]),
        ),  # fmt: skip
        nest("STRM", num("STMP", "J", [0]), num("GRAV", "s", [[0, 0, 1]])),
    )
    drone = devc(nest("STRM", num("STMP", "J", [0]), num("SCAL", "s", [10]), num("GYRO", "s", [[10, 10, 10]])),
                 dvid=2, name="Karma")  # fmt: skip
    tel = parse_telemetry(_payloads([drone + cam]))
    assert tel is not None
    assert tel.device == "HERO8 Black"
    assert set(tel.devices) == {"Karma", "HERO8 Black"}
    assert len(tel.gyro) == 5  # the camera's gyro, not the drone's
    assert "Karma/GYRO" in tel.extra and tel.extra["Karma/GYRO"]["v0"].iloc[0] == 1.0
    assert tel.iso["iso"].tolist() == [100, 200]
    assert tel.cori[["w", "x"]].iloc[0].tolist() == pytest.approx([1.0, 0.0])
    assert tel.cori[["w", "x"]].iloc[1].tolist() == pytest.approx([0.0, 1.0])
    assert "HERO8 Black/GRAV" in tel.extra


def test_malformed_payload_counted_not_fatal() -> None:
    good = [
        devc(gyro_strm(np.zeros((10, 3)), stmp_us=i * 1_000_000, tsmp=10 * (i + 1)))
        for i in range(3)
    ]
    good[1] = good[1][:-9]
    tel = parse_telemetry(_payloads(good, 1.0))
    assert tel is not None
    assert tel.bad_payloads == 1 and tel.n_payloads == 3
    assert any("malformed" in w for w in tel.warnings)
    with pytest.raises(FormatError):
        parse_telemetry(_payloads(good, 1.0), strict=True)


def test_no_devices_gives_none() -> None:
    assert parse_telemetry([]) is None
    assert parse_telemetry(_payloads([num("DVID", "L", [1])])) is None
