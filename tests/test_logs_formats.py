"""Logs tarspot does not write itself: ROS 2 MCAP bags, ArduCopter 3.x DataFlash, older PX4 ULog."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from tarspot.flight import Flight
from tarspot.logs import read_flight
from tarspot.logs.base import euler_to_quat, gps_to_utc, utc_to_gps
from tarspot.logs.msgdefs import bundled_definition, bundled_names
from tarspot.logs.synth import demo_flight
from tarspot.logs.ulog import Topic, encode_topics


@pytest.fixture(scope="module")
def truth() -> Flight:
    return demo_flight(12.0, rate_hz=20.0, autopilot="px4", seed=11)


def angle_diff(a, b):
    return (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi


# ---------------------------------------------------------------------- ROS 2 MCAP
UNIX0_NS = 1_752_000_000 * 10**9


def write_ros2_bag(
    path: Path, truth: Flight, *, empty_schemas: bool = False, pose_stamped: bool = False
) -> None:
    """A bag as PX4's uXRCE-DDS bridge + a GNSS driver would record it (log_time = Unix ns)."""
    from mcap.writer import Writer
    from mcap_ros2._dynamic import serialize_dynamic

    types = [
        "px4_msgs/msg/VehicleOdometry",
        "px4_msgs/msg/VehicleLocalPosition",
        "sensor_msgs/msg/NavSatFix",
    ]
    if pose_stamped:
        types = ["geometry_msgs/msg/PoseStamped", "sensor_msgs/msg/NavSatFix"]
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="ros2", library="test")
        enc, sid, cid = {}, {}, {}
        for t in types:
            text = bundled_definition(t)
            assert text is not None
            enc[t] = serialize_dynamic(t, text)[t]
            sid[t] = w.register_schema(t, "ros2msg", b"" if empty_schemas else text.encode())
        topics = {
            "px4_msgs/msg/VehicleOdometry": "/fmu/out/vehicle_odometry",
            "px4_msgs/msg/VehicleLocalPosition": "/fmu/out/vehicle_local_position",
            "sensor_msgs/msg/NavSatFix": "/fix",
            "geometry_msgs/msg/PoseStamped": "/mavros/local_position/pose",
        }
        for t in types:
            cid[t] = w.register_channel(topics[t], "cdr", sid[t])
        pos, vel, att, rates = truth.position, truth.velocity, truth.attitude, truth.rates
        o = truth.origin
        for i in range(len(pos)):
            ts = float(pos["t_s"].iloc[i])
            ns = UNIX0_NS + int(round(ts * 1e9))
            q = euler_to_quat(
                att["roll_rad"].iloc[i], att["pitch_rad"].iloc[i], att["yaw_rad"].iloc[i]
            )
            if not pose_stamped:
                odo = {
                    "timestamp": int(ts * 1e6),
                    "timestamp_sample": int(ts * 1e6),
                    "pose_frame": 1,
                    "position": [float(pos[c].iloc[i]) for c in ("north_m", "east_m", "down_m")],
                    "q": [float(x) for x in q],
                    "velocity_frame": 1,
                    "velocity": [float(vel[c].iloc[i]) for c in ("vn_m_s", "ve_m_s", "vd_m_s")],
                    "angular_velocity": [
                        float(rates[c].iloc[i]) for c in ("p_rad_s", "q_rad_s", "r_rad_s")
                    ],
                    "position_variance": [0.1] * 3,
                    "orientation_variance": [0.01] * 3,
                    "velocity_variance": [0.1] * 3,
                    "reset_counter": 0,
                    "quality": 100,
                }
                t = "px4_msgs/msg/VehicleOdometry"
                w.add_message(cid[t], log_time=ns, publish_time=ns, data=enc[t](odo), sequence=i)
                if i % 4 == 0:
                    lp = {
                        "timestamp": int(ts * 1e6),
                        "x": float(pos["north_m"].iloc[i]),
                        "y": float(pos["east_m"].iloc[i]),
                        "z": float(pos["down_m"].iloc[i]),
                        "xy_global": True,
                        "z_global": True,
                        "ref_lat": o.lat_deg,
                        "ref_lon": o.lon_deg,
                        "ref_alt": o.alt_m,
                        "delta_xy": [0.0, 0.0],
                        "delta_vxy": [0.0, 0.0],
                    }
                    t = "px4_msgs/msg/VehicleLocalPosition"
                    w.add_message(cid[t], log_time=ns, publish_time=ns, data=enc[t](lp), sequence=i)
            else:
                # ENU position, FLU orientation, as MAVROS publishes it
                from tarspot.logs.mcaplog import ned_frd_to_enu_flu

                qw, qx, qy, qz = ned_frd_to_enu_flu(
                    *(np.array([att[c].iloc[i]]) for c in ("roll_rad", "pitch_rad", "yaw_rad"))
                )
                msg = {
                    "header": {
                        "stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9},
                        "frame_id": "map",
                    },
                    "pose": {
                        "position": {
                            "x": float(pos["east_m"].iloc[i]),
                            "y": float(pos["north_m"].iloc[i]),
                            "z": -float(pos["down_m"].iloc[i]),
                        },
                        "orientation": {
                            "x": float(qx[0]),
                            "y": float(qy[0]),
                            "z": float(qz[0]),
                            "w": float(qw[0]),
                        },
                    },
                }
                t = "geometry_msgs/msg/PoseStamped"
                w.add_message(cid[t], log_time=ns, publish_time=ns, data=enc[t](msg), sequence=i)
        g = truth.gps
        for i in range(len(g)):
            ts = float(g["t_s"].iloc[i])
            ns = UNIX0_NS + int(round(ts * 1e9))
            fix = g["fix_type"].iloc[i] >= 3
            msg = {
                "header": {"stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9}, "frame_id": "gps"},
                "status": {"status": 0 if fix else -1, "service": 1},
                "latitude": float(g["lat_deg"].iloc[i]) if fix else 0.0,
                "longitude": float(g["lon_deg"].iloc[i]) if fix else 0.0,
                "altitude": float(g["alt_m"].iloc[i]) if fix else 0.0,
                "position_covariance": [0.0] * 9,
                "position_covariance_type": 0,
            }
            t = "sensor_msgs/msg/NavSatFix"
            w.add_message(cid[t], log_time=ns, publish_time=ns, data=enc[t](msg), sequence=i)
        w.finish()


@pytest.mark.parametrize("empty_schemas", [False, True])
def test_ros2_px4_bag(truth: Flight, tmp_path: Path, empty_schemas: bool) -> None:
    p = tmp_path / "bag.mcap"
    write_ros2_bag(p, truth, empty_schemas=empty_schemas)
    got = read_flight(p)
    assert got.meta.format == "mcap" and got.meta.autopilot == "px4"
    t0 = UNIX0_NS * 1e-9
    np.testing.assert_allclose(got.position["t_s"] - t0, truth.position["t_s"], atol=1e-6)
    for c in ("north_m", "east_m", "down_m"):
        np.testing.assert_allclose(got.position[c], truth.position[c], atol=2e-5)
    np.testing.assert_allclose(got.velocity["vd_m_s"], truth.velocity["vd_m_s"], atol=2e-5)
    np.testing.assert_allclose(got.attitude["roll_rad"], truth.attitude["roll_rad"], atol=1e-6)
    np.testing.assert_allclose(
        angle_diff(got.attitude["yaw_rad"], truth.attitude["yaw_rad"]), 0, atol=1e-6
    )
    np.testing.assert_allclose(got.rates["r_rad_s"], truth.rates["r_rad_s"], atol=2e-5)
    assert got.origin is not None and got.origin.projection == "px4"
    assert got.origin.lat_deg == pytest.approx(truth.origin.lat_deg, abs=1e-12)
    good = truth.gps["fix_type"].to_numpy() >= 3
    assert (got.gps["fix_type"].to_numpy() >= 3).sum() == good.sum()
    np.testing.assert_allclose(
        got.gps["lat_deg"].to_numpy()[good], truth.gps["lat_deg"].to_numpy()[good], atol=1e-12
    )
    # NavSatFix stamps are UTC: the recorder clock *is* UTC here
    assert got.utc_offset_s == pytest.approx(0.0, abs=1e-6)


def test_ros2_pose_stamped_enu(truth: Flight, tmp_path: Path) -> None:
    p = tmp_path / "mavros.mcap"
    write_ros2_bag(p, truth, pose_stamped=True)
    got = read_flight(p)
    for c in ("north_m", "east_m", "down_m"):
        np.testing.assert_allclose(got.position[c], truth.position[c], atol=1e-9)
    np.testing.assert_allclose(got.attitude["pitch_rad"], truth.attitude["pitch_rad"], atol=1e-9)
    np.testing.assert_allclose(
        angle_diff(got.attitude["yaw_rad"], truth.attitude["yaw_rad"]), 0, atol=1e-9
    )


def test_bundled_definitions_parse() -> None:
    from mcap_ros2._dynamic import generate_dynamic

    for name in bundled_names():
        text = bundled_definition(name)
        assert text is not None
        assert name in generate_dynamic(name, text)


# ---------------------------------------------------------------------- ArduCopter 3.x DataFlash
FMT_STRUCT = {
    "B": "B",
    "b": "b",
    "H": "H",
    "h": "h",
    "I": "I",
    "i": "i",
    "f": "f",
    "c": "h",
    "C": "H",
    "e": "i",
    "E": "I",
    "L": "i",
    "Z": "64s",
    "N": "16s",
    "n": "4s",
    "M": "B",
    "Q": "Q",
    "q": "q",
}
SCALE = {"c": 100, "C": 100, "e": 100, "E": 100, "L": 1e7}


class DF:
    """A tiny independent DataFlash encoder (struct-based) for hand-made legacy logs."""

    def __init__(self) -> None:
        self.out = bytearray()
        self.defs: dict[str, tuple[int, str, list[str]]] = {}
        self.define("FMT", 128, "BBnNZ", "Type,Length,Name,Format,Columns")

    def define(self, name: str, tid: int, fmt: str, cols: str) -> None:
        self.defs[name] = (tid, fmt, cols.split(","))
        length = 3 + struct.calcsize("<" + "".join(FMT_STRUCT[c] for c in fmt))
        self.out += b"\xa3\x95\x80" + struct.pack(
            "<BB4s16s64s", tid, length, name.encode(), fmt.encode(), cols.encode()
        )

    def add(self, name: str, **vals: float | str) -> None:
        tid, fmt, cols = self.defs[name]
        packed = []
        for c, ch in zip(cols, fmt):
            v = vals.get(c, 0)
            if ch in "ZNn":
                packed.append(str(v).encode())
            elif ch == "f":
                packed.append(float(v))
            else:
                packed.append(int(round(float(v) * SCALE.get(ch, 1))))
        self.out += (
            b"\xa3\x95"
            + bytes([tid])
            + struct.pack("<" + "".join(FMT_STRUCT[c] for c in fmt), *packed)
        )


def test_arducopter_3x_log(truth: Flight, tmp_path: Path) -> None:
    df = DF()
    df.define("PARM", 129, "Nf", "Name,Value")
    df.define("MSG", 130, "Z", "Message")
    df.define(
        "GPS",
        131,
        "BIHBcLLeeEefI",
        "Status,TimeMS,Week,NSats,HDop,Lat,Lng,RelAlt,Alt,Spd,GCrs,VZ,T",
    )
    df.define("ATT", 132, "IccccCCCC", "TimeMS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw")
    df.define("EKF1", 133, "IccCffffffccc", "TimeMS,Roll,Pitch,Yaw,VN,VE,VD,PN,PE,PD,GX,GY,GZ")
    df.define(
        "NTUN", 134, "Iffffffffff", "TimeMS,DPosX,DPosY,PosX,PosY,DVelX,DVelY,VelX,VelY,DAccX,DAccY"
    )
    df.define(
        "CTUN", 135, "Ihhhffecchh", "TimeMS,ThrIn,AngBst,ThrOut,DAlt,Alt,BarAlt,DSAlt,SAlt,DCRt,CRt"
    )
    df.define("RCOU", 136, "Ihhhhhhhh", "TimeMS,Chan1,Chan2,Chan3,Chan4,Chan5,Chan6,Chan7,Chan8")
    df.add("MSG", Message="APM:Copter V3.3.3 (9a3f3fa4)")
    df.add("PARM", Name="RC3_MIN", Value=1100)
    df.add("PARM", Name="RC3_MAX", Value=1900)
    pos, att, sp = truth.position, truth.attitude, truth.setpoints
    g = truth.gps
    gi = 0
    wk, ms = utc_to_gps(g["utc_s"].to_numpy())
    for i in range(len(pos)):
        tms = int(round(pos["t_s"].iloc[i] * 1000))
        while gi < len(g) and g["t_s"].iloc[gi] * 1000 <= tms:
            ok = g["fix_type"].iloc[gi] >= 3
            df.add(
                "GPS",
                Status=3 if ok else 1,
                TimeMS=ms[gi],
                Week=wk[gi],
                NSats=12,
                HDop=0.9,
                Lat=g["lat_deg"].iloc[gi] if ok else 0,
                Lng=g["lon_deg"].iloc[gi] if ok else 0,
                RelAlt=0,
                Alt=g["alt_m"].iloc[gi] if ok else 0,
                Spd=1,
                GCrs=0,
                VZ=0,
                T=round(g["t_s"].iloc[gi] * 1000),
            )
            gi += 1
        r, p_, y = (np.degrees(att[c].iloc[i]) for c in ("roll_rad", "pitch_rad", "yaw_rad"))
        df.add(
            "ATT",
            TimeMS=tms,
            DesRoll=r,
            Roll=r,
            DesPitch=p_,
            Pitch=p_,
            DesYaw=np.degrees(sp["yaw_rad"].iloc[i]) % 360,
            Yaw=y % 360,
        )
        df.add(
            "EKF1",
            TimeMS=tms,
            Roll=r,
            Pitch=p_,
            Yaw=y % 360,
            PN=pos["north_m"].iloc[i],
            PE=pos["east_m"].iloc[i],
            PD=pos["down_m"].iloc[i],
        )
        df.add(
            "NTUN",
            TimeMS=tms,
            DPosX=sp["north_m"].iloc[i] * 100,
            DPosY=sp["east_m"].iloc[i] * 100,
            PosX=pos["north_m"].iloc[i] * 100,
            PosY=pos["east_m"].iloc[i] * 100,
        )
        df.add(
            "CTUN", TimeMS=tms, ThrOut=450, DAlt=-sp["down_m"].iloc[i], Alt=-pos["down_m"].iloc[i]
        )
        df.add("RCOU", TimeMS=tms, Chan1=1500, Chan2=1500, Chan3=1500, Chan4=1500)
    p = tmp_path / "ac33.bin"
    p.write_bytes(bytes(df.out))
    got = read_flight(p)
    assert got.meta.format == "dataflash-bin"
    assert got.meta.firmware == "APM:Copter V3.3.3 (9a3f3fa4)"
    np.testing.assert_allclose(got.position["t_s"], np.round(truth.position["t_s"] * 1000) / 1000)
    np.testing.assert_allclose(got.position["north_m"], truth.position["north_m"], atol=2e-5)
    np.testing.assert_allclose(got.setpoints["north_m"], truth.setpoints["north_m"], atol=1e-4)
    np.testing.assert_allclose(
        got.attitude["roll_rad"], truth.attitude["roll_rad"], atol=np.radians(0.006)
    )
    np.testing.assert_allclose(
        angle_diff(got.setpoints["yaw_rad"], truth.setpoints["yaw_rad"]), 0, atol=np.radians(0.006)
    )
    np.testing.assert_allclose(got.actuators["m3"], 0.5)  # RC3_MIN/MAX = 1100/1900
    assert got.gps["utc_s"].notna().sum() == int((g["fix_type"] >= 3).sum())
    ok = g["fix_type"].to_numpy() >= 3
    np.testing.assert_allclose(
        got.gps["utc_s"].to_numpy()[ok], g["utc_s"].to_numpy()[ok], atol=1e-3
    )
    np.testing.assert_allclose(got.gps["t_s"], np.round(g["t_s"] * 1000) / 1000)
    assert got.utc_offset_s == pytest.approx(truth.utc_offset_s, abs=2e-3)
    # no ORGN/POS in 3.3: the origin comes from GPS and the EKF position, to GPS noise
    assert got.origin is not None and any("estimated from GPS" in w for w in got.meta.warnings)
    n, e, _ = got.global_to_local(truth.origin.lat_deg, truth.origin.lon_deg, truth.origin.alt_m)
    assert abs(float(n)) < 0.5 and abs(float(e)) < 0.5


def test_gps_to_utc_matches_week_ms() -> None:
    assert gps_to_utc(2369, 0)[()] == pytest.approx(315_964_800 + 2369 * 604_800 - 18)


# ---------------------------------------------------------------------- older PX4 ULog
def test_px4_old_field_names(truth: Flight, tmp_path: Path) -> None:
    """PX4 <= 1.13: lat/lon int 1e-7 and alt mm in vehicle_gps_position, rates in vehicle_attitude,
    actuator_controls_0, PWM actuator_outputs, trajectory_setpoint x/y/z, camera_trigger."""
    pos, att, g, c, sp = truth.position, truth.attitude, truth.gps, truth.controls, truth.setpoints
    t = pos["t_s"].to_numpy()
    w, x, y, z = euler_to_quat(att["roll_rad"], att["pitch_rad"], att["yaw_rad"])
    o = truth.origin
    topics = [
        Topic(
            "vehicle_local_position",
            [
                ("uint64_t", "timestamp", 0),
                ("double", "ref_lat", 0),
                ("double", "ref_lon", 0),
                ("float", "x", 0),
                ("float", "y", 0),
                ("float", "z", 0),
                ("float", "vx", 0),
                ("float", "vy", 0),
                ("float", "vz", 0),
                ("float", "ref_alt", 0),
                ("bool", "xy_global", 0),
            ],
            t,
            {
                "ref_lat": o.lat_deg,
                "ref_lon": o.lon_deg,
                "ref_alt": o.alt_m,
                "x": pos["north_m"],
                "y": pos["east_m"],
                "z": pos["down_m"],
                "vx": 0.0,
                "vy": 0.0,
                "vz": 0.0,
                "xy_global": 1,
            },
        ),
        Topic(
            "vehicle_attitude",
            [
                ("uint64_t", "timestamp", 0),
                ("float", "rollspeed", 0),
                ("float", "pitchspeed", 0),
                ("float", "yawspeed", 0),
                ("float", "q", 4),
            ],
            t,
            {
                "rollspeed": truth.rates["p_rad_s"],
                "pitchspeed": truth.rates["q_rad_s"],
                "yawspeed": truth.rates["r_rad_s"],
                "q[0]": w,
                "q[1]": x,
                "q[2]": y,
                "q[3]": z,
            },
        ),
        Topic(
            "trajectory_setpoint",
            [
                ("uint64_t", "timestamp", 0),
                ("float", "x", 0),
                ("float", "y", 0),
                ("float", "z", 0),
                ("float", "yaw", 0),
            ],
            sp["t_s"].to_numpy(),
            {"x": sp["north_m"], "y": sp["east_m"], "z": sp["down_m"], "yaw": sp["yaw_rad"]},
        ),
        Topic(
            "vehicle_gps_position",
            [
                ("uint64_t", "timestamp", 0),
                ("uint64_t", "time_utc_usec", 0),
                ("int32_t", "lat", 0),
                ("int32_t", "lon", 0),
                ("int32_t", "alt", 0),
                ("float", "hdop", 0),
                ("float", "vel_m_s", 0),
                ("uint8_t", "fix_type", 0),
                ("uint8_t", "satellites_used", 0),
            ],
            g["t_s"].to_numpy(),
            {
                "time_utc_usec": np.nan_to_num(g["utc_s"].to_numpy() * 1e6),
                "lat": np.nan_to_num(g["lat_deg"].to_numpy() * 1e7),
                "lon": np.nan_to_num(g["lon_deg"].to_numpy() * 1e7),
                "alt": np.nan_to_num(g["alt_m"].to_numpy() * 1e3),
                "hdop": g["hdop"],
                "vel_m_s": g["speed_m_s"],
                "fix_type": g["fix_type"],
                "satellites_used": g["satellites"],
            },
        ),
        Topic(
            "actuator_controls_0",
            [("uint64_t", "timestamp", 0), ("float", "control", 8)],
            c["t_s"].to_numpy(),
            {
                "control[0]": c["roll"],
                "control[1]": c["pitch"],
                "control[2]": c["yaw"],
                "control[3]": c["thrust"],
            },
        ),
        Topic(
            "actuator_outputs",
            [("uint64_t", "timestamp", 0), ("uint32_t", "noutputs", 0), ("float", "output", 16)],
            t,
            {
                "noutputs": 4,
                **{f"output[{i}]": 1000 + 1000 * truth.actuators[f"m{i + 1}"] for i in range(4)},
            },
        ),
        Topic(
            "camera_trigger",
            [
                ("uint64_t", "timestamp", 0),
                ("uint64_t", "timestamp_utc", 0),
                ("uint32_t", "seq", 0),
            ],
            truth.triggers["t_s"].to_numpy(),
            {"timestamp_utc": truth.triggers["utc_s"] * 1e6, "seq": truth.triggers["seq"]},
        ),
    ]
    p = tmp_path / "old.ulg"
    p.write_bytes(
        encode_topics(
            topics, start_s=float(t[0]), info={"sys_name": "PX4", "ver_sw_release": 0x010C0300}
        )
    )
    got = read_flight(p)
    assert got.meta.firmware == "v1.12.3-dev"
    ok = g["fix_type"].to_numpy() >= 3
    np.testing.assert_allclose(
        got.gps["lat_deg"].to_numpy()[ok], g["lat_deg"].to_numpy()[ok], atol=1.1e-7
    )
    np.testing.assert_allclose(
        got.gps["alt_m"].to_numpy()[ok], g["alt_m"].to_numpy()[ok], atol=1.1e-3
    )
    assert got.gps["lat_deg"].isna().sum() == (~ok).sum()
    np.testing.assert_allclose(got.rates["p_rad_s"], truth.rates["p_rad_s"], atol=2e-5)
    np.testing.assert_allclose(got.setpoints["east_m"], sp["east_m"], atol=2e-5)
    np.testing.assert_allclose(got.controls["thrust"], c["thrust"], atol=2e-6)
    np.testing.assert_allclose(got.actuators["m2"], truth.actuators["m2"], atol=2e-6)
    np.testing.assert_allclose(got.triggers["utc_s"], truth.triggers["utc_s"], atol=1e-6)
    assert got.triggers["lat_deg"].isna().all()  # camera_trigger carries no position
    assert got.utc_offset_s == pytest.approx(truth.utc_offset_s, abs=1e-6)


# ---------------------------------------------------------------------- ULog fast path == pyulog
def _same_flight(a: Flight, b: Flight) -> None:
    for name in a.streams():
        x, y = a.stream(name), b.stream(name)
        assert list(x.columns) == list(y.columns), name
        np.testing.assert_array_equal(x.to_numpy(), y.to_numpy(), err_msg=name)
    assert a.origin == b.origin and a.utc_offset_s == b.utc_offset_s
    assert a.meta.truncated == b.meta.truncated and a.meta.bytes_read == b.meta.bytes_read


def test_ulog_fast_path_equals_pyulog(truth: Flight, tmp_path: Path) -> None:
    from tarspot.logs import write_flight
    from tarspot.logs.ulog import read_ulog

    p = write_flight(truth, tmp_path / "f.ulg")
    data = p.read_bytes()
    for cut in (len(data), len(data) * 2 // 3 + 1, 5000):
        q = tmp_path / f"c{cut}.ulg"
        q.write_bytes(data[:cut])
        _same_flight(read_ulog(q, fast=True), read_ulog(q, fast=False))


def test_ulog_corruption_falls_back_to_pyulog_resync(truth: Flight, tmp_path: Path) -> None:
    from tarspot.logs import write_flight

    p = write_flight(truth, tmp_path / "f.ulg")
    data = bytearray(p.read_bytes())
    mid = len(data) // 2
    data[mid : mid + 3000] = (
        np.random.default_rng(0).integers(0, 256, 3000, dtype=np.uint8).tobytes()
    )
    q = tmp_path / "garbled.ulg"
    q.write_bytes(bytes(data))
    got = read_flight(q)
    assert any("corruption" in w for w in got.meta.warnings)
    full = read_flight(p)
    assert 0.8 * len(full.position) <= len(got.position) < len(full.position)
    assert got.position["t_s"].is_monotonic_increasing


@pytest.mark.parametrize("ext", [".bin", ".log", ".mcap", ".ulg"])
def test_flight_without_attitude_reads_back_without_attitude(tmp_path, ext) -> None:
    """Formats that must carry an orientation field (XKF1 Roll/Pitch/Yaw, a foxglove pose) get a
    filler when the flight has none; the reader must not mistake it for a level vehicle."""
    from tarspot.logs import read_flight, write_flight
    from tarspot.logs.synth import demo_flight

    f = demo_flight()
    g = f.replace(attitude=f.attitude.iloc[0:0])
    back = read_flight(write_flight(g, tmp_path / f"noatt{ext}"))
    assert not back.has("attitude")
    assert back.has("position")
