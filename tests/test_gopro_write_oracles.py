"""GoProWriter output read by third-party GoPro readers: GoPro's own gpmf-parser (C, via
py-gpmf-parser) and telemetry-parser (Rust, Gyroflow's). Both are optional dev oracles, not
dependencies of tarspot: these tests run where they are installed
(``pip install py-gpmf-parser telemetry-parser``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tarspot.video.gopro_write import GoProWriter

RATES = {"GYRO": 197.3, "ACCL": 203.1, "GPS5": 18.17}
N_FRAMES = 300  # 10 s: GetGPMFSampleRate skips the first and last payloads
XYZ = np.array([0.1, 0.2, 0.3])  # gyro rad/s on camera X, Y, Z


def _write(path: Path, orin: str) -> Path:
    with GoProWriter(path, width=64, height=48, start_utc_s=1.78e9, imu_orin=orin) as w:
        for _ in range(N_FRAMES):
            w.add_frame(np.zeros((48, 64, 3), np.uint8))
        end = N_FRAMES * 1001 / 30000
        t = np.arange(0.0, end, 1 / RATES["GYRO"]) + 0.0013
        w.add_gyro(t, np.tile(XYZ, (len(t), 1)))
        t = np.arange(0.0, end, 1 / RATES["ACCL"]) + 0.0007
        w.add_accl(t, np.tile([0.0, -9.81, 0.5], (len(t), 1)))
        t = np.arange(0.0, end, 1 / RATES["GPS5"]) + 0.021
        w.add_gps(t, 40.1, -88.2, 230.0, 2.5, 2.6, 3, 0.9)
    return path


@pytest.mark.parametrize("orin", ["ZXY", "yXz"])
def test_gopro_gpmf_parser_reads_the_file(tmp_path: Path, orin: str) -> None:
    pg = pytest.importorskip("py_gpmf_parser")
    from py_gpmf_parser.gopro_telemetry_extractor import GoProTelemetryExtractor

    path = _write(tmp_path / "GH010001.MP4", orin)
    h = pg.OpenMP4Source(str(path), pg.MOV_GPMF_TRAK_TYPE, pg.MOV_GPMF_TRAK_SUBTYPE, 0)
    assert h, "gpmf-parser could not open the file"
    try:
        assert pg.GetNumberPayloads(h) == 10
        assert pg.GetVideoFrameRateAndCount(h) == (N_FRAMES, 30000, 1001)
        assert pg.GetPayloadTime(h, 1)[1:] == pytest.approx((1.001, 2.002))
        for key, rate in RATES.items():
            got, first, _last = pg.GetGPMFSampleRate(h, pg.Str2FourCC(key), pg.Str2FourCC("SHUT"))
            assert got == pytest.approx(rate, rel=1e-6)  # from STMP/TSMP
        _, first, _ = pg.GetGPMFSampleRate(h, pg.Str2FourCC("GYRO"), pg.Str2FourCC("SHUT"))
        assert first == pytest.approx(0.0013, abs=1e-6)
    finally:
        pg.CloseSource(h)
    ex = GoProTelemetryExtractor(str(path))
    ex.open_source()
    try:
        gyro, _ = ex.extract_data("GYRO")
        gps, _ = ex.extract_data("GPS5")
    finally:
        ex.close()
    # gpmf-parser maps ORIN onto ORIO ("ZXY"): every ORIN gives (Z, X, Y) of the camera axes
    np.testing.assert_allclose(gyro, np.tile(XYZ[[2, 0, 1]], (len(gyro), 1)), atol=0.51 / 939)
    np.testing.assert_allclose(gps[0], [40.1, -88.2, 230.0, 2.5, 2.6], atol=1e-6)


def test_telemetry_parser_reads_the_file(tmp_path: Path) -> None:
    tp = pytest.importorskip("telemetry_parser")
    path = _write(tmp_path / "GH010002.MP4", "yXz")
    parser = tp.Parser(str(path))
    assert parser.camera == "GoPro"
    assert parser.model == "HERO8 Black"  # from udta/GPMF MINF
    imu = parser.normalized_imu()
    n_gyro = len(np.arange(0.0, N_FRAMES * 1001 / 30000, 1 / RATES["GYRO"]))
    assert len(imu) >= n_gyro - 1
    gyro = np.radians(np.array([s["gyro"] for s in imu[:50]]))
    np.testing.assert_allclose(gyro, np.tile(XYZ[[2, 0, 1]], (50, 1)), atol=1e-3)
