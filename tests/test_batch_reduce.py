"""Batch machinery on a real 2-worker LocalCluster with a stand-in analysis.

The stand-in writes per-flight folders in analyze's layout (detections.csv and grid.geojson via
``tarspot.export``, quality.json, ...) from a small JSON "log", so the field merge, the fault
tolerance (errors as values, a worker killed mid-task), the completion records and reruns are tested
against exact expected numbers. ``test_batch.py`` runs the real ``pipeline.analyze``.
"""

from __future__ import annotations

import functools
import json
import math
import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cloudpickle
import numpy as np
import pandas as pd
import pytest

from tarspot import detect, export
from tarspot.batch import merge, products
from tarspot.batch.manifest import read_manifest
from tarspot.batch.tasks import FLIGHT_OUTPUTS, run_flight
from tarspot.errors import FormatError
from tarspot.geo.earth import Origin, ned_to_geodetic

# Workers unpickle the stand-in by value (they need not import this test module).
cloudpickle.register_pickle_by_value(sys.modules[__name__])

ORIGIN = Origin(40.0, -88.0, 200.0, "wgs84")
GRID = detect.GridSpec(cell_m=5.0, azimuth_rad=0.0)


@dataclass(frozen=True)
class FakeOptions:
    out_dir: Path | None = None
    overwrite: bool = False
    camera: str = "hero8-linear"


@dataclass(frozen=True)
class FakeResult:
    out_dir: Path
    summary: dict[str, Any]


def fake_analyze(video: Any, log: Path, options: FakeOptions, *, progress: Any = None) -> FakeResult:
    """Writes analyze-shaped outputs described by the JSON 'log'."""
    text = Path(log).read_text(encoding="utf-8")
    try:
        doc = json.loads(text)
    except ValueError:
        raise FormatError(f"{log}: not a flight log") from None
    with open(doc["calls"], "a", encoding="utf-8") as fh:
        fh.write(f"{doc['name']}\n")
    if doc.get("die_once") and not Path(doc["die_once"]).exists():
        Path(doc["die_once"]).write_text("died", encoding="utf-8")
        os._exit(1)  # the worker process dies mid-task; Dask must rerun the task elsewhere
    out = Path(options.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    det = pd.DataFrame(doc["detections"], columns=["north_m", "east_m", "sigma_m", "score", "frame_index"])
    lat, lon, _ = ned_to_geodetic(det["north_m"], det["east_m"], np.zeros(len(det)), ORIGIN)
    det["lat_deg"], det["lon_deg"] = lat, lon
    det["area_m2"] = 0.01
    det["t_video_s"] = det["frame_index"] / 30.0
    det["t_log_s"] = det["t_video_s"] + 100
    # both stand-in flights share one clock and one UTC: the merge must still treat them as
    # independent passes (no shared GNSS bias between flights)
    det["utc"] = [pd.Timestamp(1_780_000_000 + t, unit="s", tz="UTC").strftime(
        "%Y-%m-%dT%H:%M:%S.%f")[:-3] + "Z" for t in det["t_log_s"]]
    det["off_nadir_rad"] = 0.1
    det["sharpness"] = 1.0
    export.points_csv(det, out / "detections.csv", overwrite=True)
    cells = pd.DataFrame(doc["cells"], columns=["cell_i", "cell_j", "observed_m2", "dry_m2", "n_looks"])
    cells["observed_frac"] = 1.0
    cells["dry_frac"] = cells["dry_m2"] / cells["observed_m2"]
    corners = GRID.corners(cells["cell_i"].to_numpy(), cells["cell_j"].to_numpy())
    rings = []
    for c in corners:
        la, lo, _ = ned_to_geodetic(c[:, 0], c[:, 1], np.zeros(4), ORIGIN)
        rings.append(np.column_stack([lo, la]))
    export.polygons_geojson(rings, cells, out / "grid.geojson", overwrite=True)
    export.write_json({"usable_frac": doc.get("usable", 0.9), "headline": f"ok {doc['name']}"},
                      out / "quality.json", overwrite=True)
    for name in FLIGHT_OUTPUTS:
        if not (out / name).exists():
            (out / name).write_text("{}\n" if name.endswith("json") else "x\n", encoding="utf-8")
    n = int(doc.get("frames", 5))
    for k in range(n + 1):
        if progress:
            progress(k, n, "frames")
    sus = detect.aggregate(det.assign(north_m=det["north_m"], east_m=det["east_m"]), origin=ORIGIN)
    return FakeResult(out, {"n_suspects": len(sus), "start_utc": "2026-06-12T10:00:00Z"})


FLIGHT_FN = functools.partial(run_flight, analyze_fn=fake_analyze, options_cls=FakeOptions)

A = {"name": "A",
     "detections": [[10.0, 10.0, 1.0, 0.5, 1], [10.1, 10.0, 1.0, 0.6, 2], [30.0, 30.0, 1.0, 0.4, 3]],
     "cells": [[2, 2, 25.0, 0.5, 3], [6, 6, 25.0, 0.0, 2]]}
B = {"name": "B",
     "detections": [[10.6, 10.0, 1.0, 0.7, 1], [-20.0, 5.0, 1.0, 0.3, 4]],
     "cells": [[2, 2, 20.0, 1.5, 2], [-4, 1, 25.0, 0.0, 1]]}


def _write_flights(tmp: Path, *, die_once: bool = False, south: str = "south") -> Path:
    calls = tmp / "calls.txt"
    for name, doc in (("a", A), ("b", B)):
        d = dict(doc, calls=str(calls))
        if die_once and name == "a":
            d["die_once"] = str(tmp / "died")
        (tmp / f"{name}.log").write_text(json.dumps(d), encoding="utf-8")
        (tmp / f"{name}.mp4").write_bytes(b"not really a video")
    (tmp / "c.log").write_text("this is not a log\n", encoding="utf-8")
    (tmp / "c.mp4").write_bytes(b"x")
    m = tmp / "season.csv"
    m.write_text(
        "id,video,log,field,date,camera\n"
        "fa,a.mp4,a.log,north,2026-06-12,hero8-linear\n"
        "fb,b.mp4,b.log,north,2026-06-12,\n"
        f"fc,c.mp4,c.log,{south},2026-06-12,\n",
        encoding="utf-8",
    )
    return m


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    # dashboard_address=None would still bind :8787 (distributed 2026.11); a free port does not
    # collide with the other test process under pytest-xdist
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=":0") as cluster, Client(cluster) as c:
        yield c


def _calls(tmp: Path) -> list[str]:
    p = tmp / "calls.txt"
    return p.read_text(encoding="utf-8").split() if p.exists() else []


def test_batch_failures_merges_and_rerun(client: Any, tmp_path: Path) -> None:
    from tarspot.batch.engine import run_batch

    man = read_manifest(_write_flights(tmp_path), options_cls=FakeOptions)
    out = tmp_path / "out"
    statuses: list[Any] = []
    res = run_batch(man, out, client=client, flight_fn=FLIGHT_FN,
                    on_status=lambda s: statuses.append((s.flights_finished, s.frames_done)))
    by_id = {o.flight_id: o for o in res.flights}
    assert [o.flight_id for o in res.flights] == ["fa", "fb", "fc"]
    assert by_id["fa"].status == by_id["fb"].status == "done"
    assert by_id["fc"].status == "failed"
    assert by_id["fc"].error == f"{tmp_path / 'c.log'}: not a flight log"
    assert by_id["fc"].error_type == "FormatError"
    for fid in ("fa", "fb"):
        assert all((out / "flights" / fid / n).is_file() for n in FLIGHT_OUTPUTS)
        rec = json.loads((out / "flights" / fid / "flight.json").read_text())
        assert rec["status"] == "done" and rec["options"] == (
            {"camera": "hero8-linear"} if fid == "fa" else {})
    assert not (out / "flights" / "fc" / "flight.json").exists()
    # live progress: every flight finished, 2 × 5 frames counted
    assert statuses[-1] == (3, 10.0)

    # field merge: P1 seen by both flights is one suspect; the shared cell sums both flights
    sus = pd.read_csv(out / "fields" / "north" / "2026-06-12" / "suspects.csv")
    assert len(sus) == 3
    p1 = sus.loc[sus["n_flights"] == 2]
    assert len(p1) == 1 and p1["flights"].iloc[0] == "fa;fb" and p1["n_hits"].iloc[0] == 3
    assert p1["first_seen_utc"].iloc[0] == "2026-05-28T20:28:20.033Z"
    assert p1["last_seen_utc"].iloc[0] == "2026-05-28T20:28:20.066Z"
    n1, e1, _ = ned_to_geodetic(10.2667, 10.0, 0.0, ORIGIN)  # inverse-variance mean of 10, 10.1, 10.6
    assert abs(p1["lat"].iloc[0] - n1) < 2e-6 and abs(p1["lon"].iloc[0] - e1) < 2e-6
    grid = json.loads((out / "fields" / "north" / "2026-06-12" / "grid.geojson").read_text())
    props = sorted((f["properties"] for f in grid["features"]), key=lambda p: -p["observed_m2"])
    assert len(props) == 3
    top = props[0]
    assert top["observed_m2"] == pytest.approx(45.0)
    assert top["dry_m2"] == pytest.approx(2.0)
    assert top["dry_frac"] == pytest.approx(2.0 / 45.0)
    assert top["severity"] == 2 and top["n_looks"] == 5 and top["n_flights"] == 2
    assert top["n_suspects"] == 1
    assert sorted(p["severity"] for p in props) == [0, 0, 2]

    season = pd.read_csv(out / "season.csv")
    north = season[season["field"] == "north"].iloc[0]
    assert (north["flights"], north["failed_flights"], north["cells"]) == (2, 0, 3)
    assert north["infected_area_m2"] == 25.0 and north["cells_sev2"] == 1
    assert north["suspects"] == 3 and north["usable_frac_min"] == 0.9
    south = season[season["field"] == "south"].iloc[0]
    assert (south["flights"], south["failed_flights"]) == (0, 1)

    # batch-level layers and index
    fc = json.loads((out / "suspects.geojson").read_text())
    assert len(fc["features"]) == 3 and "crs" not in fc
    assert {f["properties"]["field"] for f in fc["features"]} == {"north"}
    html = (out / "report.html").read_text()
    assert 'href="flights/fa/report.html"' in html and 'href="flights/fb/report.html"' in html
    assert "not a flight log" in html and "http" not in html.replace("http://www.w3.org", "")
    import re
    import xml.etree.ElementTree as ET

    svgs = re.findall(r"<svg.*?</svg>", html, flags=re.S)
    assert len(svgs) == 1  # one map: north on 2026-06-12 (south has no successful flight)
    root = ET.fromstring(svgs[0])
    ns = "{http://www.w3.org/2000/svg}"
    assert len(root.findall(f"{ns}polygon")) == 3 and len(root.findall(f"{ns}circle")) == 3
    flights = pd.read_csv(out / "flights.csv")
    assert list(flights["status"]) == ["done", "done", "failed"]
    doc = json.loads((out / "batch.json").read_text())
    assert doc["flights"] == {"total": 3, "done": 2, "skipped": 0, "failed": 1}
    assert doc["failures"][0]["flight_id"] == "fc"
    assert sorted(_calls(tmp_path)) == ["A", "B"]

    # rerun: complete flights and the unchanged field are not redone; the broken one is retried
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "flights").rglob("*") if p.is_file()}
    field_mtime = (out / "fields" / "north" / "2026-06-12" / "grid.geojson").stat().st_mtime_ns
    res2 = run_batch(man, out, client=client, flight_fn=FLIGHT_FN)
    assert [o.status for o in res2.flights] == ["skipped", "skipped", "failed"]
    assert sorted(_calls(tmp_path)) == ["A", "B"]
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert (out / "fields" / "north" / "2026-06-12" / "grid.geojson").stat().st_mtime_ns == field_mtime
    assert {f.field: f.status for f in res2.fields}["north"] == "skipped"
    assert pd.read_csv(out / "season.csv").equals(season)

    # nothing to do at all: no task is submitted, the batch outputs are rewritten
    only_good = type(man)(path=man.path, flights=man.flights[:2])
    res_ok = run_batch(only_good, out, client=client, flight_fn=FLIGHT_FN)
    assert [o.status for o in res_ok.flights] == ["skipped", "skipped"]
    assert sorted(_calls(tmp_path)) == ["A", "B"]

    # a partial flight (no completion record) is redone, the rest stays
    (out / "flights" / "fb" / "flight.json").unlink()
    res3 = run_batch(man, out, client=client, flight_fn=FLIGHT_FN)
    assert [o.status for o in res3.flights] == ["skipped", "done", "failed"]
    assert sorted(_calls(tmp_path)) == ["A", "B", "B"]


def test_worker_killed_mid_task_is_retried_without_duplicates(client: Any, tmp_path: Path) -> None:
    from tarspot.batch.engine import run_batch

    man = read_manifest(_write_flights(tmp_path, die_once=True), options_cls=FakeOptions)
    man = type(man)(path=man.path, flights=man.flights[:2])
    out = tmp_path / "out"
    res = run_batch(man, out, client=client, flight_fn=FLIGHT_FN)
    assert [o.status for o in res.flights] == ["done", "done"]
    assert (tmp_path / "died").exists()
    assert sorted(_calls(tmp_path)) == ["A", "A", "B"]  # A ran twice: once killed, once complete
    leftovers = [p for p in out.rglob("*") if p.name.endswith(".part")]
    assert leftovers == []
    assert sorted(p.name for p in (out / "flights" / "fa").iterdir()) == sorted(
        [*FLIGHT_OUTPUTS, "flight.json", "detections.prj", "detections.csvt"])


def test_merge_conserves_area_on_a_rotated_field_grid() -> None:
    cells = pd.DataFrame({"cell_i": [0, 0, 1, 1], "cell_j": [0, 1, 0, 1],
                          "observed_m2": [25.0, 25.0, 12.0, 50.0], "dry_m2": [1.0, 0.0, 0.5, 2.0],
                          "n_looks": [1, 1, 1, 2], "observed_frac": [1.0, 1.0, 0.5, 1.0]})
    corners = GRID.corners(cells["cell_i"].to_numpy(), cells["cell_j"].to_numpy())
    lat, lon, _ = ned_to_geodetic(corners[..., 0], corners[..., 1], np.zeros((4, 4)), ORIGIN)
    cells["corners_lat"] = [tuple(r) for r in lat]
    cells["corners_lon"] = [tuple(r) for r in lon]
    lay = merge.FlightLayers("x", pd.DataFrame({"lat_deg": [], "lon_deg": [], "sigma_m": []}),
                             cells, 5.0, 0.0)
    frame = merge.FieldFrame(Origin(40.00001, -88.00002, 0.0, "wgs84"),
                             detect.GridSpec(cell_m=5.0, azimuth_rad=math.radians(30)))
    g = merge.merge_grid([lay], frame)
    assert g["observed_m2"].sum() == pytest.approx(112.0)
    assert g["dry_m2"].sum() == pytest.approx(3.5)
    assert len(g) > 4  # a rotated grid spreads the cells over more field cells


def test_grid_geojson_round_trip_measures_cell_and_azimuth(tmp_path: Path) -> None:
    spec = detect.GridSpec(cell_m=4.0, azimuth_rad=math.radians(20))
    i, j = np.array([0, 3, -2]), np.array([0, 1, 5])
    corners = spec.corners(i, j)
    rings = []
    for c in corners:
        la, lo, _ = ned_to_geodetic(c[:, 0], c[:, 1], np.zeros(4), ORIGIN)
        rings.append(np.column_stack([lo, la]))
    props = pd.DataFrame({"observed_m2": [16.0, 8.0, 16.0], "dry_m2": [0.0, 0.1, 0.2],
                          "n_looks": [1, 2, 3], "observed_frac": [1.0, 0.5, 1.0]})
    export.polygons_geojson(rings, props, tmp_path / "grid.geojson", overwrite=True)
    cells, cell_m, az = products.read_grid_cells(tmp_path / "grid.geojson")
    assert len(cells) == 3
    assert cell_m == pytest.approx(4.0, abs=0.01)
    assert math.degrees(az) == pytest.approx(20.0, abs=0.05)


def test_batch_without_dask_says_how_to_install(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text("video,log\nv.mp4,l.bin\n", encoding="utf-8")
    code = (
        "import sys; sys.modules['dask'] = None; sys.modules['distributed'] = None\n"
        "from tarspot.cli.main import main\n"
        f"main(['batch', {str(tmp_path / 'm.csv')!r}, '--out', {str(tmp_path / 'o')!r}])\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert 'pip install "tarspot[dask]"' in r.stderr
    assert "Traceback" not in r.stderr


def test_manifest_and_merge_do_not_import_dask(tmp_path: Path) -> None:
    code = (
        "import sys, tarspot.batch, tarspot.batch.reduce, tarspot.batch.index, tarspot.cli.batch\n"
        "print([m for m in ('dask', 'distributed') if m in sys.modules])\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout + r.stderr


def crashing_task(spec: Any, flight_dir: str, **kw: Any) -> Any:
    """A task that raises instead of returning an error value (what a KilledWorker looks like)."""
    if spec.flight_id == "fc":
        raise RuntimeError("worker exploded")
    return FLIGHT_FN(spec, flight_dir, **kw)


def test_a_crashed_task_is_reported_and_its_field_still_merged(client: Any, tmp_path: Path) -> None:
    from tarspot.batch.engine import run_batch

    evil = '<script>alert("x")</script> & co'
    man = read_manifest(_write_flights(tmp_path, south=f'"{evil.replace(chr(34), chr(34) * 2)}"'),
                        options_cls=FakeOptions)
    assert man.flights[2].field == evil
    res = run_batch(man, tmp_path / "out", client=client, flight_fn=crashing_task)
    assert [o.status for o in res.flights] == ["done", "done", "failed"]
    assert res.flights[2].error == "task failed on the cluster: RuntimeError: worker exploded"
    assert {f.field: f.status for f in res.fields} == {"north": "done", evil: "done"}
    season = pd.read_csv(tmp_path / "out" / "season.csv")
    assert season.set_index("field").loc[evil, "failed_flights"] == 1
    # the field folder name is safe, and the index page escapes the name
    assert (tmp_path / "out" / "fields" / "script-alert-x-script-co").is_dir()
    html = (tmp_path / "out" / "report.html").read_text()
    assert "<script>" not in html and "&lt;script&gt;alert(&quot;x&quot;)&lt;/script&gt; &amp; co" in html


def test_overwrite_recomputes_on_the_same_client(client: Any, tmp_path: Path) -> None:
    from tarspot.batch.engine import run_batch

    man = read_manifest(_write_flights(tmp_path), options_cls=FakeOptions)
    man = type(man)(path=man.path, flights=man.flights[:2])
    run_batch(man, tmp_path / "out", client=client, flight_fn=FLIGHT_FN)
    res = run_batch(man, tmp_path / "out", client=client, flight_fn=FLIGHT_FN, overwrite=True)
    assert [o.status for o in res.flights] == ["done", "done"]
    assert sorted(_calls(tmp_path)) == ["A", "A", "B", "B"]
