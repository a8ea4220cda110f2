"""Flight logs: every writer read back by the REAL third-party readers and by tarspot's readers."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from tarspot.errors import FormatError, InputError, MissingDataError, OutputExistsError
from tarspot.flight import STREAMS, Flight
from tarspot.logs import EXTENSIONS, NoPositionError, detect_format, read_flight, write_flight
from tarspot.logs.base import gps_to_utc, utc_to_gps
from tarspot.logs.synth import demo_flight

FORMAT_OF = {
    ".ulg": "ulog",
    ".bin": "dataflash-bin",
    ".log": "dataflash-text",
    ".mcap": "mcap",
    ".csv": "csv",
}


def angle_diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi


#: how exactly each format stores a column (absolute tolerance), by (stream, column)
def tolerance(ext: str, stream: str, column: str) -> float:
    if ext in (".csv", ".mcap"):
        return 1e-9
    if ext in (".bin", ".log"):
        if column in ("alt_m",) and stream in ("gps", "triggers"):
            return 0.006  # 'e' = centimetres
        if stream == "actuators":
            return 6e-4  # whole PWM microseconds over a 1000 us range
        if column in ("lat_deg", "lon_deg") and stream != "global_position":
            return 1.1e-7  # 'L' = 1e-7 degrees
        if column in ("lat_deg", "lon_deg"):
            return 1.1e-7
        if column == "hdop":
            return 0.006
    if column in ("lat_deg", "lon_deg"):
        return 1e-9 if ext == ".ulg" else 1.1e-7
    if column == "utc_s":
        return 1e-6 if ext == ".ulg" else 1e-3
    # float32 storage of metres / radians
    return 2e-5


@pytest.fixture(scope="module")
def flights() -> dict[str, Flight]:
    return {
        ap: demo_flight(20.0, rate_hz=25.0, autopilot=ap, seed=3) for ap in ("ardupilot", "px4")
    }


@pytest.fixture(scope="module")
def written(
    flights: dict[str, Flight], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("logs")
    out = {}
    for ext in EXTENSIONS:
        ap = "px4" if ext in (".ulg", ".mcap") else "ardupilot"
        out[ext] = write_flight(flights[ap], d / f"flight{ext}")
    return out


def source_flight(flights: dict[str, Flight], ext: str) -> Flight:
    return flights["px4" if ext in (".ulg", ".mcap") else "ardupilot"]


# ---------------------------------------------------------------------- tarspot's own readers
@pytest.mark.parametrize("ext", list(EXTENSIONS))
def test_round_trip_tarspot_reader(
    ext: str, flights: dict[str, Flight], written: dict[str, Path]
) -> None:
    src = source_flight(flights, ext)
    got = read_flight(written[ext])
    assert got.meta.format == FORMAT_OF[ext]
    assert not got.meta.truncated and got.meta.bytes_read == got.meta.bytes_total
    assert got.meta.warnings == ()
    for name in STREAMS:
        a, b = src.stream(name), got.stream(name)
        assert len(a) == len(b), (name, len(a), len(b))
        np.testing.assert_allclose(b["t_s"], a["t_s"], atol=1e-6, err_msg=name)
        for c in a.columns:
            if c == "t_s":
                continue
            assert c in b.columns, (name, c)
            va, vb = a[c].to_numpy(np.float64), b[c].to_numpy(np.float64)
            assert (np.isfinite(va) == np.isfinite(vb)).all(), (name, c)
            ok = np.isfinite(va)
            diff = angle_diff(va[ok], vb[ok]) if c == "yaw_rad" else va[ok] - vb[ok]
            tol = tolerance(ext, name, c)
            assert np.max(np.abs(diff), initial=0) <= tol, (name, c, np.max(np.abs(diff)), tol)
    assert got.origin is not None and src.origin is not None
    assert got.origin.lat_deg == pytest.approx(src.origin.lat_deg, abs=1e-7)
    assert got.origin.lon_deg == pytest.approx(src.origin.lon_deg, abs=1e-7)
    assert got.origin.alt_m == pytest.approx(src.origin.alt_m, abs=0.01)
    expected_proj = {".ulg": "px4", ".bin": "ardupilot", ".log": "ardupilot"}.get(
        ext, src.origin.projection
    )
    assert got.origin.projection == expected_proj
    assert got.utc_offset_s == pytest.approx(src.utc_offset_s, abs=1e-3)
    assert got.controls_unit == "normalised"
    assert got.meta.autopilot == src.meta.autopilot
    if ext in (".bin", ".log"):
        assert got.meta.vehicle == "ArduCopter"
        assert "V4.5.7" in got.meta.firmware
        assert got.meta.extra["params"]["PSC_POSXY_P"] == pytest.approx(1.0)
    if ext == ".ulg":
        assert got.meta.vehicle == "PX4" and got.meta.firmware == "v1.15.0"
        assert got.meta.extra["params"]["MPC_XY_P"] == pytest.approx(0.95)


def test_write_flight_atomic_and_overwrite(flights: dict[str, Flight], tmp_path: Path) -> None:
    p = tmp_path / "x.bin"
    write_flight(flights["ardupilot"], p)
    before = p.read_bytes()
    with pytest.raises(OutputExistsError):
        write_flight(flights["ardupilot"], p, overwrite=False)
    assert p.read_bytes() == before
    assert [q.name for q in tmp_path.iterdir()] == ["x.bin"]  # no temporary left behind
    with pytest.raises(InputError, match="extension"):
        write_flight(flights["ardupilot"], tmp_path / "x.txt")
    q = write_flight(flights["ardupilot"], tmp_path / "x.txt", format="bin")
    assert detect_format(q) == "dataflash-bin"


def test_detect_format_by_content_not_extension(written: dict[str, Path], tmp_path: Path) -> None:
    for ext, p in written.items():
        renamed = tmp_path / f"renamed{ext}.dat"
        renamed.write_bytes(p.read_bytes())
        assert detect_format(renamed) == FORMAT_OF[ext]
        assert read_flight(renamed).meta.format == FORMAT_OF[ext]


# ---------------------------------------------------------------------- pyulog
def test_ulog_read_by_pyulog(written: dict[str, Path], flights: dict[str, Flight]) -> None:
    from pyulog import ULog

    src = flights["px4"]
    u = ULog(str(written[".ulg"]))
    assert not u.file_corruption
    assert u.msg_info_dict["sys_name"] == "PX4"
    names = {d.name for d in u.data_list}
    assert {
        "vehicle_local_position",
        "vehicle_local_position_setpoint",
        "vehicle_attitude",
        "vehicle_angular_velocity",
        "sensor_combined",
        "vehicle_gps_position",
        "vehicle_global_position",
        "vehicle_torque_setpoint",
        "vehicle_thrust_setpoint",
        "actuator_motors",
        "camera_capture",
    } <= names
    lp = u.get_dataset("vehicle_local_position").data
    np.testing.assert_allclose(lp["timestamp"] * 1e-6, src.position["t_s"], atol=1e-6)
    np.testing.assert_allclose(lp["x"], src.position["north_m"], atol=2e-5)
    np.testing.assert_allclose(lp["vz"], src.velocity["vd_m_s"], atol=2e-5)
    assert lp["ref_lat"][0] == pytest.approx(src.origin.lat_deg, abs=1e-12)
    gps = u.get_dataset("vehicle_gps_position").data
    ok = np.isfinite(src.gps["utc_s"].to_numpy())
    np.testing.assert_allclose(
        gps["time_utc_usec"][ok] * 1e-6, src.gps["utc_s"].to_numpy()[ok], atol=1e-6
    )
    np.testing.assert_array_equal(gps["fix_type"], src.gps["fix_type"].to_numpy().astype(int))
    att = u.get_dataset("vehicle_attitude").data
    q = np.stack([att[f"q[{i}]"] for i in range(4)], axis=1)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    th = u.get_dataset("vehicle_thrust_setpoint").data
    np.testing.assert_allclose(-th["xyz[2]"], src.controls["thrust"], atol=1e-6)
    cam = u.get_dataset("camera_capture").data
    np.testing.assert_array_equal(cam["seq"], src.triggers["seq"].to_numpy().astype(int))
    assert float(u.initial_parameters["MPC_XY_P"]) == pytest.approx(0.95)


def test_ulog_info_console_script(written: dict[str, Path]) -> None:
    exe = Path(sys.executable).with_name("ulog_info")
    r = subprocess.run([str(exe), str(written[".ulg"])], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "vehicle_local_position" in r.stdout
    assert "SW Version: v1.15.0" in r.stdout
    assert "corrupt" not in r.stdout.lower()


# ---------------------------------------------------------------------- pymavlink
def _pymavlink_all(path: Path, text: bool) -> dict[str, list[dict]]:
    from pymavlink import DFReader

    r = DFReader.DFReader_text(str(path)) if text else DFReader.DFReader_binary(str(path))
    out: dict[str, list[dict]] = {}
    while True:
        m = r.recv_match()
        if m is None:
            break
        out.setdefault(m.get_type(), []).append(m.to_dict())
    return out


@pytest.mark.parametrize("ext", [".bin", ".log"])
def test_dataflash_read_by_pymavlink(
    ext: str, written: dict[str, Path], flights: dict[str, Flight], capfd
) -> None:
    src = flights["ardupilot"]
    msgs = _pymavlink_all(written[ext], text=ext == ".log")
    out, err = capfd.readouterr()
    assert out == "" and err == "", (out, err)  # pymavlink had nothing to complain about
    for name in (
        "FMT",
        "FMTU",
        "MULT",
        "PARM",
        "VER",
        "MSG",
        "MODE",
        "ORGN",
        "GPS",
        "POS",
        "ATT",
        "RATE",
        "PSCN",
        "PSCE",
        "PSCD",
        "XKF1",
        "IMU",
        "RCOU",
        "CAM",
        "TRIG",
        "CTUN",
    ):
        assert name in msgs, name
    assert len(msgs["XKF1"]) == len(src.position)
    np.testing.assert_allclose([m["PN"] for m in msgs["XKF1"]], src.position["north_m"], atol=2e-5)
    np.testing.assert_allclose(
        [m["TimeUS"] * 1e-6 for m in msgs["ATT"]], src.attitude["t_s"], atol=1e-6
    )
    np.testing.assert_allclose(
        [m["Roll"] for m in msgs["ATT"]], np.degrees(src.attitude["roll_rad"]), atol=1e-3
    )
    np.testing.assert_allclose(
        [m["TPN"] for m in msgs["PSCN"]], src.setpoints["north_m"], atol=2e-5
    )
    np.testing.assert_allclose(
        [m["Lat"] for m in msgs["POS"]], src.global_position["lat_deg"], atol=1.1e-7
    )
    gps = msgs["GPS"]
    ok = np.isfinite(src.gps["utc_s"].to_numpy())
    utc = gps_to_utc([m["GWk"] for m in gps], [m["GMS"] for m in gps])
    np.testing.assert_allclose(utc[ok], src.gps["utc_s"].to_numpy()[ok], atol=1e-3)
    assert [m["Type"] for m in msgs["ORGN"]] == [0, 1]
    assert msgs["ORGN"][0]["Lat"] == pytest.approx(src.origin.lat_deg, abs=1e-7)
    assert msgs["VER"][0]["FWS"].startswith("ArduCopter V4.5.7")
    params = {m["Name"]: m["Value"] for m in msgs["PARM"]}
    assert params["MOT_PWM_MIN"] == 1000 and params["PSC_POSXY_P"] == pytest.approx(1.0)
    assert [m["Img"] for m in msgs["CAM"]] == src.triggers["seq"].astype(int).tolist()


def test_dataflash_units_and_clock_in_pymavlink(
    written: dict[str, Path], flights: dict[str, Flight]
) -> None:
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(written[".bin"]))
    gps_fmt = r.formats[r.name_to_id["GPS"]]
    assert gps_fmt.units is not None and gps_fmt.get_unit("Alt") == "m"
    assert gps_fmt.get_unit("Lat") == "deglatitude"
    m = r.recv_match(type="XKF1")
    src = flights["ardupilot"]
    # pymavlink's own clock: GPS week/ms minus its fixed 18 s leap offset, then TimeUS
    assert m._timestamp == pytest.approx(src.utc_offset_s + src.position["t_s"].iloc[0], abs=1e-3)
    assert [mode for mode, _, _ in r.flightmode_list()] == ["AUTO"]


def test_text_and_binary_twins_agree(written: dict[str, Path]) -> None:
    a = _pymavlink_all(written[".bin"], text=False)
    b = _pymavlink_all(written[".log"], text=True)
    for name in ("GPS", "POS", "ATT", "RATE", "PSCN", "XKF1", "IMU", "RCOU", "CAM", "ORGN", "PARM"):
        assert len(a[name]) == len(b[name]), name
        for x, y in zip(a[name][:50], b[name][:50]):
            for k, v in x.items():
                if isinstance(v, float):
                    assert y[k] == pytest.approx(v, rel=1e-6, abs=1e-6, nan_ok=True), (name, k)
                elif k != "mavpackettype":
                    assert str(y[k]) == str(v), (name, k)


# ---------------------------------------------------------------------- mcap
def test_mcap_read_by_mcap_library(written: dict[str, Path], flights: dict[str, Flight]) -> None:
    import jsonschema
    from mcap.reader import make_reader

    src = flights["px4"]
    with open(written[".mcap"], "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None
        topics = {c.topic: c for c in summary.channels.values()}
        assert {"/gps", "/global_position", "/pose", "/tf", "/tarspot/position"} <= set(topics)
        schemas = {s.id: s for s in summary.schemas.values()}
        names = {schemas[c.schema_id].name for c in topics.values()}
        assert {"foxglove.LocationFix", "foxglove.PoseInFrame", "foxglove.FrameTransform"} <= names
        counts = summary.statistics.channel_message_counts
        # the foxglove visualisation topics are decimated to 10 Hz (source is 25 Hz, 20 s)
        assert counts[topics["/pose"].id] == 201
        assert counts[topics["/gps"].id] == int(np.isfinite(src.gps["lat_deg"]).sum())
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert json.loads(meta["tarspot"]["origin"])["projection"] == "px4"
        fixes = []
        blocks = []
        for schema, channel, message in reader.iter_messages(
            topics=["/gps", "/pose", "/tarspot/position"]
        ):
            obj = json.loads(message.data)
            jsonschema.validate(obj, json.loads(schema.data))
            if channel.topic == "/gps":
                fixes.append(obj)
            elif channel.topic == "/tarspot/position":
                blocks.append(obj)
                assert message.log_time == round(obj["t_s"][0] * 1e9)
            else:
                q = obj["pose"]["orientation"]
                assert np.hypot(
                    np.hypot(q["x"], q["y"]), np.hypot(q["z"], q["w"])
                ) == pytest.approx(1.0)
    good = src.gps[np.isfinite(src.gps["lat_deg"])]
    np.testing.assert_allclose([f["latitude"] for f in fixes], good["lat_deg"], atol=1e-12)
    assert len(blocks) == 21  # one block per second of log
    np.testing.assert_array_equal(np.concatenate([b["t_s"] for b in blocks]), src.position["t_s"])
    np.testing.assert_array_equal(
        np.concatenate([b["north_m"] for b in blocks]), src.position["north_m"]
    )


def test_mcap_foxglove_only_reads_pose_and_fixes(
    flights: dict[str, Flight], tmp_path: Path
) -> None:
    from tarspot.logs.mcaplog import write_mcap

    src = flights["px4"]
    p = write_mcap(src, tmp_path / "fox.mcap", tarspot_channels=False)
    got = read_flight(p)
    np.testing.assert_allclose(got.position["north_m"], src.position["north_m"], atol=1e-9)
    np.testing.assert_allclose(got.position["down_m"], src.position["down_m"], atol=1e-9)
    att = src.at("attitude", src.position["t_s"].to_numpy())
    np.testing.assert_allclose(got.attitude["roll_rad"], att["roll_rad"], atol=1e-9)
    np.testing.assert_allclose(angle_diff(got.attitude["yaw_rad"], att["yaw_rad"]), 0, atol=1e-9)
    assert len(got.gps) == int(np.isfinite(src.gps["lat_deg"]).sum())
    assert got.origin == src.origin  # from the tarspot metadata record


# ---------------------------------------------------------------------- bad input
def test_empty_file(tmp_path: Path) -> None:
    p = tmp_path / "empty.bin"
    p.write_bytes(b"")
    with pytest.raises(FormatError, match="empty"):
        read_flight(p)


def test_missing_and_directory(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such file"):
        read_flight(tmp_path / "nope.ulg")
    with pytest.raises(InputError, match="directory"):
        read_flight(tmp_path)


def test_png_is_named(tmp_path: Path) -> None:
    import cv2

    p = tmp_path / "flight.bin"
    ok, buf = cv2.imencode(".png", np.zeros((8, 8, 3), np.uint8))
    p.write_bytes(buf.tobytes())
    with pytest.raises(FormatError, match="PNG image"):
        read_flight(p)


def test_random_bytes_and_plain_text(tmp_path: Path) -> None:
    p = tmp_path / "junk.ulg"
    p.write_bytes(np.random.default_rng(1).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    with pytest.raises(FormatError, match="not a flight log"):
        read_flight(p)
    q = tmp_path / "notes.log"
    q.write_text("hello world\nthis is not a log\n")
    with pytest.raises(FormatError, match="text that is not a flight log"):
        read_flight(q)


@pytest.mark.parametrize("ext", list(EXTENSIONS))
def test_log_without_position_is_clear_error(
    ext: str, flights: dict[str, Flight], tmp_path: Path
) -> None:
    src = flights["px4" if ext in (".ulg", ".mcap") else "ardupilot"]
    keep = {"attitude": src.attitude, "rates": src.rates, "imu": src.imu}
    bare = Flight.build(meta=src.meta, **keep)
    p = write_flight(bare, tmp_path / f"nopos{ext}")
    with pytest.raises(NoPositionError, match="no position") as ei:
        read_flight(p)
    assert isinstance(ei.value, MissingDataError) and isinstance(ei.value, FormatError)
    assert "attitude" in str(ei.value)


@pytest.mark.parametrize("ext", list(EXTENSIONS))
def test_gps_only_log_derives_local_position(
    ext: str, flights: dict[str, Flight], tmp_path: Path
) -> None:
    src = flights["ardupilot"]
    only = Flight.build(gps=src.gps, attitude=src.attitude, meta=src.meta)
    got = read_flight(write_flight(only, tmp_path / f"gpsonly{ext}"))
    assert len(got.position) == int(np.isfinite(src.gps["lat_deg"]).sum())
    assert any("derived from gps" in w for w in got.meta.warnings)
    assert got.origin is not None
    lat, lon, _ = got.local_to_global(
        got.position["north_m"], got.position["east_m"], got.position["down_m"]
    )
    good = src.gps[np.isfinite(src.gps["lat_deg"])]
    np.testing.assert_allclose(lat, good["lat_deg"], atol=2e-7)
    np.testing.assert_allclose(lon, good["lon_deg"], atol=2e-7)


@pytest.mark.parametrize("ext", list(EXTENSIONS))
def test_nan_fix_and_bad_timestamps_are_counted(
    ext: str, flights: dict[str, Flight], tmp_path: Path
) -> None:
    """Non-monotonic and duplicated timestamps, NaN and zero-fix GPS: handled and counted."""
    src = flights["ardupilot"]
    gps = src.gps.copy()
    gps.loc[10:14, ["lat_deg", "lon_deg", "alt_m"]] = np.nan
    gps.loc[10:14, "fix_type"] = 0
    gps.loc[10:14, "utc_s"] = np.nan
    att = src.attitude
    # a shuffled block and three repeated samples, written as the log would hold them
    bad = pd.concat([att.iloc[:100], att.iloc[95:98], att.iloc[100:]], ignore_index=True)
    bad = pd.concat(
        [bad.iloc[:50], bad.iloc[60:70], bad.iloc[50:60], bad.iloc[70:]], ignore_index=True
    )
    p = tmp_path / f"bad{ext}"
    # write the raw streams without Flight.build's cleaning
    raw = src.replace(attitude=bad, gps=gps)
    write_flight(raw, p)
    got = read_flight(p)
    assert len(got.attitude) == len(att)
    assert got.attitude["t_s"].is_monotonic_increasing
    # CSV rows are keyed by time, so the writer already merged the repeats
    expected = {} if ext == ".csv" else {"attitude": 3}
    assert dict(got.meta.dropped) == expected
    assert int((got.gps["fix_type"] == 0).sum()) == int((gps["fix_type"] == 0).sum())
    assert got.gps["lat_deg"].isna().sum() == gps["lat_deg"].isna().sum()
    assert got.utc_offset_s == pytest.approx(src.utc_offset_s, abs=1e-3)
    assert got.summary()["dropped"] == expected


def test_non_monotonic_messages_in_a_bin_are_sorted_and_counted(
    written: dict[str, Path], tmp_path: Path
) -> None:
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(written[".bin"]))
    tid = r.name_to_id["ATT"]
    offs = list(r.offsets[tid])
    length = r.formats[tid].len
    r.close()
    data = bytearray(written[".bin"].read_bytes())
    a, b = offs[30], offs[40]
    rec_a, rec_b = bytes(data[a : a + length]), bytes(data[b : b + length])
    data[a : a + length], data[b : b + length] = rec_b, rec_a  # two ATT samples out of order
    c = offs[60]
    data[offs[61] : offs[61] + length] = data[c : c + length]  # and one repeated sample
    p = tmp_path / "shuffled.bin"
    p.write_bytes(bytes(data))
    got = read_flight(p)
    src = read_flight(written[".bin"])
    assert got.attitude["t_s"].is_monotonic_increasing
    assert got.meta.dropped == {"attitude": 1}
    assert len(got.attitude) == len(src.attitude) - 1


def test_non_monotonic_csv_rows(tmp_path: Path) -> None:
    p = tmp_path / "user.csv"
    p.write_text(
        "time_ms,north_m,east_m,down_m,lat_deg,lon_deg,yaw_deg\n"
        "1000,0,0,-10,40.0,-88.0,0\n"
        "3000,2,0,-10,,,90\n"
        "2000,1,0,-10,,,45\n"
        "2000,1,0,-10,,,45\n"
        "4000,3,nan,-10,,,180\n"
    )
    got = read_flight(p)
    np.testing.assert_allclose(got.position["t_s"], [1, 2, 3, 4])
    np.testing.assert_allclose(got.position["north_m"], [0, 1, 2, 3])
    assert np.isnan(got.position["east_m"].iloc[3])
    np.testing.assert_allclose(np.degrees(got.attitude["yaw_rad"].abs()), [0, 45, 90, 180])
    assert got.meta.dropped == {"position": 1, "attitude": 1}
    assert len(got.global_position) == 1


def test_readers_print_nothing_and_warnings_are_logged(
    written: dict[str, Path], tmp_path: Path, capfd, caplog
) -> None:
    data = bytearray(written[".bin"].read_bytes())
    data[200_000:202_000] = bytes(2000)  # 2 KB of garbage mid-file: pymavlink prints "Skipped..."
    p = tmp_path / "garbled.bin"
    p.write_bytes(bytes(data[:-7]))
    with caplog.at_level(logging.WARNING, logger="tarspot.logs"):
        got = read_flight(p)
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert got.meta.truncated and got.meta.bytes_read < got.meta.bytes_total
    assert any("read" in r.getMessage() and "bytes" in r.getMessage() for r in caplog.records)


def test_gps_time_conversions() -> None:
    # 2017-01-01 onwards GPS - UTC = 18 s; GPS week 2369 starts 2025-06-01T00:00:18 UTC - 18 s
    utc = np.array([1_483_228_800.0, 1_752_000_000.25, 1_230_768_000.0 + 3600])
    wk, ms = utc_to_gps(utc)
    np.testing.assert_allclose(gps_to_utc(wk, ms), utc, atol=1e-6)
    gps_seconds = 315_964_800 + wk * 604_800 + ms / 1000
    np.testing.assert_allclose(gps_seconds - utc, [18, 18, 15])
    assert np.isnan(gps_to_utc(0, 1000.0))


# ---------------------------------------------------------------------- tarspot info
@pytest.mark.parametrize("ext", list(EXTENSIONS))
def test_tarspot_info_every_format(ext: str, written: dict[str, Path]) -> None:
    from click.testing import CliRunner

    from tarspot.cli.main import cli

    r = CliRunner().invoke(cli, ["info", str(written[ext])])
    assert r.exit_code == 0, r.output
    assert FORMAT_OF[ext] in r.output
    assert "position" in r.output and "setpoints" in r.output
    # --json, in a real process: nothing but JSON on stdout
    p = subprocess.run(
        [sys.executable, "-m", "tarspot", "info", "--json", str(written[ext])],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    info = json.loads(p.stdout)
    assert info["format"] == FORMAT_OF[ext]
    assert info["has_setpoints"] and info["has_triggers"]
    assert info["streams"]["position"]["rate_hz"] == pytest.approx(25.0, rel=1e-3)
    assert info["start_utc"].startswith("2025-07-08T")
    assert info["gps_quality"]["fix3d_fraction"] > 0.9


def test_tarspot_info_bad_input_exit_2(tmp_path: Path) -> None:
    p = tmp_path / "x.bin"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    r = subprocess.run(
        [sys.executable, "-m", "tarspot", "info", str(p)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert "PNG" in r.stderr and "Traceback" not in r.stderr


# ---------------------------------------------------------------------- what the simulator writes
@pytest.mark.parametrize("ext", list(EXTENSIONS))
def test_simulator_style_flight_round_trips(ext: str, tmp_path: Path) -> None:
    """SI controls (a unit string with commas) and the extra columns the simulator fills."""
    base = demo_flight(
        10.0, rate_hz=20.0, autopilot="px4" if ext == ".ulg" else "ardupilot", seed=2
    )
    g = base.gps.assign(vn_m_s=1.5, ve_m_s=-0.5, vd_m_s=0.1, course_rad=np.arctan2(-0.5, 1.5))
    sp = base.setpoints.assign(vn_m_s=2.0, ve_m_s=0.0, vd_m_s=-0.25)
    tr = base.triggers.assign(rel_alt_m=12.0, roll_rad=0.01, pitch_rad=-0.02, yaw_rad=1.0)
    unit = "SI: N*m, N*m, N*m, N"
    c = base.controls.assign(thrust=base.controls["thrust"] * 20.0)
    src = base.replace(gps=g, setpoints=sp, triggers=tr, controls=c, controls_unit=unit)
    got = read_flight(write_flight(src, tmp_path / f"sim{ext}"))
    assert got.controls_unit == unit
    np.testing.assert_allclose(got.controls["thrust"], c["thrust"], rtol=1e-6)
    np.testing.assert_allclose(got.setpoints["vn_m_s"], 2.0, atol=1e-6)
    np.testing.assert_allclose(got.setpoints["vd_m_s"], -0.25, atol=1e-6)
    ok = np.isfinite(g["lat_deg"].to_numpy())
    np.testing.assert_allclose(got.gps["vd_m_s"].to_numpy()[ok], 0.1, atol=1e-6)
    np.testing.assert_allclose(
        got.gps["course_rad"].to_numpy()[ok], np.arctan2(-0.5, 1.5), atol=1e-4
    )
    np.testing.assert_allclose(got.triggers["yaw_rad"], 1.0, atol=2e-4)
    np.testing.assert_allclose(got.triggers["pitch_rad"], -0.02, atol=2e-4)
    if ext in (".bin", ".log", ".csv", ".mcap"):
        np.testing.assert_allclose(got.triggers["rel_alt_m"], 12.0, atol=0.006)


def test_foxglove_mcap_on_wall_clock_is_utc(flights: dict[str, Flight], tmp_path: Path) -> None:
    """A recorder that stamps log_time and LocationFix.timestamp with Unix time: the log clock is UTC."""
    from tarspot.logs.mcaplog import write_mcap

    src = flights["px4"]
    shift = 1_752_000_000.0
    moved = {
        n: src.stream(n).assign(t_s=src.stream(n)["t_s"] + shift)
        for n in ("position", "attitude", "gps")
    }
    wall = Flight.build(**moved, meta=src.meta)
    got = read_flight(write_mcap(wall, tmp_path / "wall.mcap", tarspot_channels=False))
    assert got.utc_offset_s == pytest.approx(0.0, abs=1e-6)
    assert got.summary()["start_utc"] == "2025-07-08T18:40:01Z"
    assert got.origin is None  # foxglove topics carry no EKF origin; the metadata had none


def test_text_log_with_crlf_and_banner(written: dict[str, Path], tmp_path: Path) -> None:
    """Windows line ends and a banner before the first FMT (old logs) read the same."""
    text = written[".log"].read_bytes()
    p = tmp_path / "dos.log"
    p.write_bytes(b"Ardupilot log download\r\nInit done\r\n" + text.replace(b"\n", b"\r\n"))
    a, b = read_flight(written[".log"]), read_flight(p)
    assert b.meta.format == "dataflash-text" and not b.meta.truncated
    for name in ("position", "gps", "setpoints", "triggers", "actuators"):
        np.testing.assert_array_equal(a.stream(name).to_numpy(), b.stream(name).to_numpy())
    assert b.meta.extra["params"] == a.meta.extra["params"]
    assert b.meta.firmware == a.meta.firmware


@pytest.mark.parametrize("ext", [".bin", ".log"])
def test_dataflash_controls_without_rates_and_rates_without_controls(
    ext: str, flights, tmp_path: Path
) -> None:
    src = flights["ardupilot"]
    only_controls = src.replace(rates=src.rates.iloc[:0])
    got = read_flight(write_flight(only_controls, tmp_path / f"c{ext}"))
    np.testing.assert_allclose(got.controls["roll"], src.controls["roll"], atol=1e-6)
    assert got.meta.extra["sources"]["rates"] == "IMU gyro"  # RATE holds no body rates here
    only_rates = src.replace(controls=src.controls.iloc[:0])
    got = read_flight(write_flight(only_rates, tmp_path / f"r{ext}"))
    assert not got.has("controls")
    np.testing.assert_allclose(got.rates["q_rad_s"], src.rates["q_rad_s"], atol=2e-5)


@pytest.mark.parametrize("ext", list(EXTENSIONS))
def test_streams_the_flight_lacks_stay_empty(ext: str, flights, tmp_path: Path) -> None:
    src = flights["ardupilot"]
    part = Flight.build(
        position=src.position, attitude=src.attitude, gps=src.gps, meta=src.meta, origin=src.origin
    )
    got = read_flight(write_flight(part, tmp_path / f"part{ext}"))
    have = {n for n in STREAMS if got.has(n)}
    assert {"position", "attitude", "gps"} <= have
    # derived copies are allowed (ULog/MCAP carry rates or pose alongside), invented data is not
    assert not ({"velocity", "setpoints", "controls", "actuators", "triggers", "imu"} & have)
