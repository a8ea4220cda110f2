"""Logs written from simulated flights open cleanly in the real third-party readers and read
back through tarspot's own readers (the analyzer's code path) to the same trajectory."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from tarspot.logs import read_flight, write_flight
from tarspot.sim.run import simulate
from tarspot.sim.scenario import Scenario


@pytest.fixture(scope="module")
def result():
    return simulate(Scenario.load("full").with_overrides({"duration_s": 40.0}))


@pytest.fixture(scope="module")
def written(result, tmp_path_factory):
    d = tmp_path_factory.mktemp("simlogs")
    out = {}
    for ext, ap in (("bin", "ardupilot"), ("log", "ardupilot"), ("ulg", "px4"), ("mcap", "px4")):
        f = result.to_flight(autopilot=ap)
        out[ext] = (f, write_flight(f, d / f"flight.{ext}"))
    return out


def test_pyulog_opens_without_warnings(written, capsys) -> None:
    from pyulog import ULog

    _, path = written["ulg"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ulog = ULog(str(path))
    names = {d.name for d in ulog.data_list}
    assert {"vehicle_local_position", "vehicle_attitude", "vehicle_gps_position"} <= names or {
        "vehicle_local_position", "vehicle_attitude", "sensor_gps"} <= names  # fmt: skip
    assert not getattr(ulog, "file_corruption", False)
    assert capsys.readouterr().out == ""


@pytest.mark.parametrize("ext", ["bin", "log"])
def test_pymavlink_opens_without_warnings(written, ext, capsys) -> None:
    from pymavlink import mavutil

    _, path = written[ext]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        mlog = mavutil.mavlink_connection(str(path))
        types: dict[str, int] = {}
        while True:
            m = mlog.recv_match()
            if m is None:
                break
            t = m.get_type()
            types[t] = types.get(t, 0) + 1
        if hasattr(mlog, "close"):
            mlog.close()
    assert "BAD_DATA" not in types
    for t in ("GPS", "ATT", "ORGN"):
        assert types.get(t, 0) > 0, (t, sorted(types))
    assert types.get("CAM", 0) + types.get("TRIG", 0) > 0
    out = capsys.readouterr().out
    assert "bad" not in out.lower()


@pytest.mark.parametrize("ext", ["bin", "log", "ulg", "mcap"])
def test_round_trip_same_trajectory(result, written, ext) -> None:
    flight, path = written[ext]
    back = read_flight(path)
    assert back.meta.autopilot == flight.meta.autopilot
    assert not back.meta.truncated
    assert back.origin is not None
    assert back.origin.projection == flight.origin.projection
    assert back.origin.lat_deg == pytest.approx(flight.origin.lat_deg, abs=1e-7)
    t = flight.position.t_s.to_numpy()[2:-2]
    got = back.at("position", t)
    for c in ("north_m", "east_m", "down_m"):
        assert np.nanmax(np.abs(got[c].to_numpy() - flight.at("position", t)[c].to_numpy())) < 0.01
    # global positions, GPS with UTC and triggers survive
    gb, gf = back.gps, flight.gps
    assert len(gb) == pytest.approx(len(gf), abs=1)
    assert back.utc_offset_s == pytest.approx(result.utc_start_s, abs=0.01)
    assert np.nanmax(np.abs(back.at("gps", gf.t_s.to_numpy()[1:-1]).lat_deg.to_numpy()
                            - gf.lat_deg.to_numpy()[1:-1])) < 1e-6  # fmt: skip
    assert len(back.triggers) == len(flight.triggers)
    sp_t = flight.setpoints.t_s.to_numpy()[2:-2]
    assert np.nanmax(np.abs(back.at("setpoints", sp_t).north_m.to_numpy()
                            - flight.at("setpoints", sp_t).north_m.to_numpy())) < 0.01  # fmt: skip
    # the estimate the log carries is near the truth (GPS-grade), not equal to it
    tr = result.truth.set_index("t_s").loc[t]
    err = np.hypot(got.north_m.to_numpy() - tr.north_m.to_numpy(),
                   got.east_m.to_numpy() - tr.east_m.to_numpy())  # fmt: skip
    assert 0.05 < np.median(err) < 6.0
