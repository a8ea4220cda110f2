"""``tarspot batch`` end to end: real flights (real DataFlash log + H.264 video) through the real
``pipeline.analyze`` on a 2-worker LocalCluster: a broken flight, field merges, reruns, batch ==
analyze, and a split video."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from tarspot.batch.manifest import read_manifest
from tarspot.pipeline import OUTPUT_FILES, AnalyzeOptions, analyze

SAME_FILES = ("suspects.geojson", "grid.geojson", "track.geojson", "footprints.geojson",
              "suspects.csv", "detections.csv", "frames.csv", "suspects.kml")


SCENARIO = """\
base = "gps"
name = "batch-test"
[trajectory]
kind = "survey"
field_length_m = 12.0
field_width_m = 8.0
field_north_m = 2.0
field_east_m = -8.0
altitude_m = 4.0
speed_m_s = 2.0
hover_s = 1.0
"""


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> dict[str, Any]:
    """Two small simulated survey flights over the same field (seeds 1 and 2: different GPS
    errors and wind), each a DataFlash log + GoPro-like MP4 from ``tarspot simulate --video``,
    and a broken log."""
    root = tmp_path_factory.mktemp("batch_flights")
    (root / "survey.toml").write_text(SCENARIO, encoding="utf-8")
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "tarspot", "-q", "simulate", "--scenario", "survey.toml",
             "--seed", str(seed), "--out", f"f{seed}.bin", "--video", f"f{seed}.mp4",
             "--resolution", "320x180", "--fps", "2", "--field", "small"],
            cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for seed in (1, 2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    (root / "broken.bin").write_bytes(b"\x00\x01 definitely not a flight log")
    (root / "season.csv").write_text(
        "id,video,log,field,date\n"
        "f1,f1.mp4,f1.bin,north,2026-06-12\n"
        "f2,f2.mp4,f2.bin,north,2026-06-12\n"
        "f3,f1.mp4,broken.bin,south,2026-06-12\n",
        encoding="utf-8",
    )
    return {"root": root, "manifest": root / "season.csv"}


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    # dashboard_address=None would still bind :8787 (distributed 2026.11); a free port does not
    # collide with the other test process under pytest-xdist
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=":0") as cluster, Client(cluster) as c:
        yield c


@pytest.fixture(scope="module")
def batch(flights: dict[str, Any], client: Any, tmp_path_factory) -> dict[str, Any]:
    from tarspot.batch.engine import run_batch

    out = tmp_path_factory.mktemp("batch_out") / "season"
    man = read_manifest(flights["manifest"])
    seen: list[Any] = []
    res = run_batch(man, out, client=client, on_status=lambda s: seen.append(
        (s.flights_finished, s.frames_done, s.frames_total)))
    return {"out": out, "result": res, "manifest": man, "status": seen}


def _grid_sum(path: Path, key: str) -> float:
    fc = json.loads(path.read_text())
    return float(sum(f["properties"][key] for f in fc["features"]))


def test_two_complete_one_failure_and_field_merge(batch: dict[str, Any]) -> None:
    out, res = batch["out"], batch["result"]
    assert [(o.flight_id, o.status) for o in res.flights] == [
        ("f1", "done"), ("f2", "done"), ("f3", "failed")]
    f3 = res.flights[2]
    assert "broken.bin" in f3.error and f3.error_type == "FormatError"
    for fid in ("f1", "f2"):
        d = out / "flights" / fid
        assert all((d / n).is_file() for n in OUTPUT_FILES)
        assert not (d / ".tarspot-checkpoint").exists()
    # progress: every flight accounted for, all frames of both good flights counted
    last = batch["status"][-1]
    assert last[0] == 3 and last[1] == last[2] > 0

    # both flights flew the same field: plants both saw merge into one field suspect each
    f1 = pd.read_csv(out / "flights" / "f1" / "suspects.csv")
    f2 = pd.read_csv(out / "flights" / "f2" / "suspects.csv")
    field = pd.read_csv(out / "fields" / "north" / "2026-06-12" / "suspects.csv")
    both = field[field["n_flights"] == 2]
    assert len(both) >= 3 and len(field) < len(f1) + len(f2)
    assert set(both["flights"]) == {"f1;f2"}
    assert set(field.loc[field["n_flights"] == 1, "flights"]) <= {"f1", "f2"}
    # every detection of both flights is in exactly one field suspect
    assert field["n_hits"].sum() == f1["n_hits"].sum() + f2["n_hits"].sum()
    from tarspot.geo.earth import metres_per_degree

    mlat, mlon = metres_per_degree(float(field["lat"].mean()))

    def nearest(df: pd.DataFrame, r: Any) -> float:
        return float(np.hypot((df["lat"] - r["lat"]) * mlat, (df["lon"] - r["lon"]) * mlon).min())

    # a merged suspect sits between what each flight saw (within the 2.5 m link limit)
    for _, r in both.iterrows():
        assert nearest(f1, r) <= 2.5 and nearest(f2, r) <= 2.5
    # a suspect of one flight only has no suspect of the other flight right on top of it
    for _, r in field[field["n_flights"] == 1].iterrows():
        other = f2 if r["flights"] == "f1" else f1
        assert nearest(other, r) > 0.3

    # the field grid conserves the area observed and dry over both flights
    g = out / "fields" / "north" / "2026-06-12" / "grid.geojson"
    for key in ("observed_m2", "dry_m2"):
        flights_sum = sum(_grid_sum(out / "flights" / f / "grid.geojson", key) for f in ("f1", "f2"))
        assert _grid_sum(g, key) == pytest.approx(flights_sum, rel=1e-6)
    season = pd.read_csv(out / "season.csv")
    north = season[season["field"] == "north"].iloc[0]
    cells = json.loads(g.read_text())["features"]
    assert north["cells"] == len(cells)
    assert north["cells_sev1"] + north["cells_sev2"] + north["cells_sev3"] == sum(
        1 for c in cells if c["properties"]["severity"] >= 1)
    assert north["suspects"] == len(field) and north["flights"] == 2
    assert season[season["field"] == "south"].iloc[0]["failed_flights"] == 1
    html = (out / "report.html").read_text()
    assert 'href="flights/f1/report.html"' in html and "broken.bin" in html


def test_rerun_does_no_work_twice(batch: dict[str, Any], client: Any) -> None:
    from tarspot.batch.engine import run_batch

    out = batch["out"]
    before = {p: p.stat().st_mtime_ns for p in (out / "flights").rglob("*") if p.is_file()}
    fields_before = {p: p.stat().st_mtime_ns for p in (out / "fields").rglob("*") if p.is_file()}
    res = run_batch(batch["manifest"], out, client=client)
    assert [o.status for o in res.flights] == ["skipped", "skipped", "failed"]
    assert {p: p.stat().st_mtime_ns for p in before} == before
    north = {p: t for p, t in fields_before.items() if "north" in p.parts}
    assert {p: p.stat().st_mtime_ns for p in north} == north
    assert [f.status for f in res.fields] == ["skipped", "skipped"]  # f3 failed the same way


def test_batch_of_one_flight_equals_analyze(flights: dict[str, Any], batch: dict[str, Any],
                                            tmp_path: Path) -> None:
    root = flights["root"]
    direct = analyze(root / "f1.mp4", root / "f1.bin", AnalyzeOptions(out_dir=str(tmp_path / "a")))
    bdir = batch["out"] / "flights" / "f1"
    for name in SAME_FILES:
        assert (bdir / name).read_bytes() == (direct.out_dir / name).read_bytes(), name
    qa = json.loads((direct.out_dir / "quality.json").read_text())
    qb = json.loads((bdir / "quality.json").read_text())
    assert qa["quality"] == qb["quality"] and qa["tables"] == qb["tables"]
    rec = json.loads((bdir / "flight.json").read_text())
    assert rec["summary"]["suspects"] == direct.summary["suspects"]
    # same results, but the task ran within its thread budget: one core (one worker thread),
    # decoding inline, or - the last of three tasks on two workers - both workers' cores;
    # analyze alone used its defaults
    threads = qb["options"]["threads"]
    assert threads in (1, 2) and qb["options"]["workers"] == threads
    assert (qa["options"]["threads"], qa["options"]["workers"]) == (None, 2)
    budgets = sorted(json.loads((batch["out"] / "flights" / f / "quality.json").read_text())[
        "options"]["threads"] for f in ("f1", "f2"))
    assert budgets in ([1, 1], [1, 2])


def _warm_state(dask_worker: Any) -> dict[str, Any]:
    import sys

    from tarspot.color import lut

    return {"plugins": [n for n in dask_worker.plugins if n.startswith("tarspot-warm-up")],
            "pipeline": "tarspot.pipeline" in sys.modules, "luts": len(lut._memo)}


def test_workers_are_warmed_once_by_the_batch_plugin(batch: dict[str, Any], client: Any) -> None:
    # run_batch registered the warm-up plugin: every worker imported the analysis stack and holds
    # the default colour table, and a later batch does not register a second copy
    states = client.run(_warm_state)
    assert len(states) == 2
    for st in states.values():
        assert len(st["plugins"]) == 1 and st["pipeline"] and st["luts"] >= 1


def test_split_video_matches_unsplit(flights: dict[str, Any], batch: dict[str, Any], client: Any,
                                     tmp_path: Path) -> None:
    from tarspot.batch.engine import run_batch
    from tarspot.batch.segments import video_duration_s

    man = read_manifest(flights["manifest"])
    man = type(man)(path=man.path, flights=man.flights[:1])
    duration = video_duration_s(man.flights[0])[0]
    res = run_batch(man, tmp_path / "split", client=client, split_s=duration / 2)
    (o,) = res.flights
    assert o.status == "done", o.error
    d = tmp_path / "split" / "flights" / "f1"
    assert all((d / n).is_file() for n in OUTPUT_FILES)
    assert not (d / "segments").exists() and not (d / ".tarspot-checkpoint").exists()
    whole = batch["out"] / "flights" / "f1"
    fa, fb = pd.read_csv(whole / "frames.csv"), pd.read_csv(d / "frames.csv")
    # the same candidate frames, in order, each analyzed once
    assert fa["frame_index"].tolist() == fb["frame_index"].tolist()
    # differences only where the segment boundary cuts a thinning bin / restarts the blur baseline
    assert (fa["status"] != fb["status"]).sum() <= 0.05 * len(fa)
    sa, sb = pd.read_csv(whole / "suspects.csv"), pd.read_csv(d / "suspects.csv")
    assert abs(len(sa) - len(sb)) <= max(2, 0.1 * len(sa))
    from tarspot.geo.earth import metres_per_degree

    mlat, mlon = metres_per_degree(float(sa["lat"].mean()))
    near = [np.hypot((sb["lat"] - r["lat"]) * mlat, (sb["lon"] - r["lon"]) * mlon).min() < 0.5
            for _, r in sa.iterrows()]
    assert np.mean(near) >= 0.9


def test_cli_attaches_via_env_json_summary_and_exit_code(
        flights: dict[str, Any], batch: dict[str, Any], client: Any) -> None:
    # a rerun through the CLI attached to the running cluster by DASK_SCHEDULER_ADDRESS: complete
    # flights are skipped, the broken one fails again -> exit code 2, JSON summary on stdout
    env = dict(os.environ, DASK_SCHEDULER_ADDRESS=client.scheduler.address)
    r = subprocess.run(
        [sys.executable, "-m", "tarspot", "batch", str(flights["manifest"]),
         "--out", str(batch["out"]), "--json"],
        capture_output=True, text=True, timeout=120, env=env,
    )
    assert r.returncode == 2, r.stderr
    doc = json.loads(r.stdout)
    assert (doc["done"], doc["skipped"], doc["failed"]) == (0, 2, 1)
    assert doc["failures"][0]["flight_id"] == "f3"
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("tarspot: error: 1 of 3 flights failed")
    assert doc["cluster"]["address"] == client.scheduler.address and not doc["cluster"]["local"]


def test_open_client_attaches_to_a_scheduler(client: Any) -> None:
    from tarspot.batch.cluster import open_client
    from tarspot.errors import InputError

    with open_client(scheduler=client.scheduler.address) as (c, info):
        assert not info.local and info.n_workers == 2 and info.address == client.scheduler.address
        assert c.submit(sum, [1, 2], pure=False).result() == 3
    with pytest.raises(InputError, match="--workers starts a local cluster"):
        with open_client(scheduler=client.scheduler.address, workers=2):
            pass
    with pytest.raises(InputError, match="cannot reach the Dask scheduler"):
        with open_client(scheduler="tcp://127.0.0.1:1", connect_timeout_s=1.0):
            pass


def _worker_config() -> tuple[Any, Any]:
    import dask.config

    return (dask.config.get("distributed.worker.profile.enabled"),
            dask.config.get("distributed.admin.tick.interval"),
            dask.config.get("distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"))


def test_local_cluster_is_tuned_for_long_tasks() -> None:
    # no dashboard: no 10 ms task-thread sampling for it; event loops checked once a second
    from tarspot.batch.cluster import open_client

    with open_client(workers=1, dashboard=False) as (c, info):
        assert info.local and info.n_workers == 1 and info.n_threads == 1
        assert set(c.run(_worker_config).values()) == {(False, "1s", None)}


def test_single_flight_paths_do_not_import_dask() -> None:
    code = (
        "import sys\nimport tarspot.pipeline, tarspot.cli.analyze\n"
        "from tarspot.cli.main import main\n"
        "try:\n    main(['analyze', '--help'])\nexcept SystemExit:\n    pass\n"
        "print([m for m in ('dask', 'distributed') if m in sys.modules])\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout + r.stderr
