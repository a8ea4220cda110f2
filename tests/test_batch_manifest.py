"""Batch manifests: CSV and TOML, chapters, typed per-flight options, errors that name the row/key."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pytest

from tarspot.batch.manifest import read_manifest, resolve_option_name
from tarspot.batch.segments import plan_segments
from tarspot.errors import InputError


@dataclass(frozen=True)
class Opts:
    """Stands in for AnalyzeOptions: the manifest only needs its fields and types."""

    camera: str = "hero8-linear"
    space: str = "lab"
    time_offset_s: float | None = None
    every_s: float | None = None
    max_blur: float = 0.5
    keyframes_only: bool = False
    thresholds: Path | None = None
    cell_m: float = 5.0
    out_dir: Path | None = None


def _files(tmp: Path, *names: str) -> None:
    for n in names:
        (tmp / n).parent.mkdir(parents=True, exist_ok=True)
        (tmp / n).write_bytes(b"x")


def test_csv_manifest_paths_chapters_options(tmp_path: Path) -> None:
    _files(tmp_path, "v/GX010001.MP4", "v/GX020001.MP4", "a.bin", "b.MP4", "b.ulg", "t.toml")
    m = tmp_path / "m.csv"
    m.write_text(
        "# a comment line\n"
        "id,video,log,field,date,camera,time-offset,every,keyframes_only,thresholds\n"
        "n1,v/GX010001.MP4;v/GX020001.MP4,a.bin,north,2026-06-12,hero8-wide,0.5,,yes,t.toml\n"
        "\n"
        ",b.MP4,b.ulg,south,2026-06-13,,,,no,\n",
        encoding="utf-8",
    )
    man = read_manifest(m, options_cls=Opts)
    a, b = man.flights
    assert a.flight_id == "n1"
    assert a.videos == (tmp_path / "v/GX010001.MP4", tmp_path / "v/GX020001.MP4")
    assert a.log == tmp_path / "a.bin" and a.log.is_absolute()
    assert (a.field, a.date) == ("north", "2026-06-12")
    assert a.option_dict() == {"camera": "hero8-wide", "time_offset_s": 0.5,
                               "keyframes_only": True, "thresholds": tmp_path / "t.toml"}
    # derived id, empty cells are defaults
    assert b.flight_id == "south-2026-06-13-b"
    assert b.option_dict() == {"keyframes_only": False}
    assert b.video == tmp_path / "b.MP4"
    assert [s.flight_id for s in man.fields()["south"]] == ["south-2026-06-13-b"]
    assert a.source == "m.csv line 3"


def test_toml_manifest_with_defaults(tmp_path: Path) -> None:
    _files(tmp_path, "a.mp4", "a.bin", "c1.mp4", "c2.mp4", "c.ulg")
    m = tmp_path / "m.toml"
    m.write_text(
        '[defaults]\nspace = "hsv"\nfield = "home"\n\n'
        '[[flight]]\nvideo = "a.mp4"\nlog = "a.bin"\ndate = 2026-07-01\nevery_s = 0.5\n\n'
        '[[flight]]\nid = "c"\nvideo = ["c1.mp4", "c2.mp4"]\nlog = "c.ulg"\nfield = "far"\n'
        'space = "lab"\n',
        encoding="utf-8",
    )
    man = read_manifest(m, options_cls=Opts, defaults={"max_blur": "0.7"})
    a, c = man.flights
    assert (a.field, a.date, a.flight_id) == ("home", "2026-07-01", "home-2026-07-01-a")
    assert a.option_dict() == {"space": "hsv", "every_s": 0.5, "max_blur": 0.7}
    assert c.field == "far" and c.date is None
    assert c.videos == (tmp_path / "c1.mp4", tmp_path / "c2.mp4")
    assert c.option_dict()["space"] == "lab"
    # fingerprints change with options and with the inputs' content
    fp = a.fingerprint()
    (tmp_path / "a.bin").write_bytes(b"longer content")
    assert a.fingerprint() != fp


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("video,log,colour\nv.mp4,l.bin,red\n", "m.csv line 2: unknown column/key 'colour'"),
        ("video,log,every_s\nv.mp4,l.bin,fast\n", "m.csv line 2: every_s"),
        ("video,log,keyframes_only\nv.mp4,l.bin,maybe\n", "expected true/false"),
        ("video,log,date\nv.mp4,l.bin,12/06/2026\n", "line 2: date '12/06/2026' is not YYYY-MM-DD"),
        ("video,field\nv.mp4,x\n", "m.csv line 2: missing 'log'"),
        ("id,video,log\na,v.mp4,l.bin\na,v.mp4,l.bin\n", "line 3: flight id 'a' is already used by"),
        ("id,video,log\na b/c,v.mp4,l.bin\n", "line 2: id 'a b/c' must be"),
        ("video,log,out_dir\nv.mp4,l.bin,x\n", "set by tarspot batch"),
        ("video,log\n", "lists no flights"),
    ],
)
def test_csv_errors_name_the_line(tmp_path: Path, text: str, needle: str) -> None:
    m = tmp_path / "m.csv"
    m.write_text(text, encoding="utf-8")
    with pytest.raises(InputError) as e:
        read_manifest(m, options_cls=Opts)
    assert needle in str(e.value)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ('[[flight]]\nvideo = "v"\nlog = "l"\nspeed = 3\n', "[[flight]] #1: unknown column/key 'speed'"),
        ('[[flight]]\nvideo = "v"\nlog = "l"\n[[flight]]\nvideo = "w"\ncamera = 1\n',
         "[[flight]] #2: missing 'log'"),
        ('[[flight]]\nvideo = "v"\nlog = "l"\nmax_blur = "x"\n', "#1: max_blur"),
        ('[defaults]\nlog = "l"\n[[flight]]\nvideo = "v"\n', "[defaults]: log must be given per"),
        ('[[flight]\nvideo = 1\n', "not valid TOML"),
        ('flights_list = 1\n', "unknown top-level key"),
    ],
)
def test_toml_errors_name_the_table(tmp_path: Path, text: str, needle: str) -> None:
    m = tmp_path / "m.toml"
    m.write_text(text, encoding="utf-8")
    with pytest.raises(InputError) as e:
        read_manifest(m, options_cls=Opts)
    assert needle in str(e.value)


def test_missing_files_are_reported_per_flight_not_fatal(tmp_path: Path) -> None:
    (tmp_path / "m.csv").write_text("video,log\nnope.mp4,nope.bin\n", encoding="utf-8")
    (spec,) = read_manifest(tmp_path / "m.csv", options_cls=Opts).flights
    missing = spec.missing_inputs()
    assert len(missing) == 2 and "nope.mp4: no such file" in missing[0]


def test_option_name_matching() -> None:
    names = ["time_offset_s", "every_s", "max_blur", "canopy_height_m"]
    assert resolve_option_name("Time-Offset", names) == "time_offset_s"
    assert resolve_option_name("canopy_height", names) == "canopy_height_m"
    assert resolve_option_name("max_blur", names) == "max_blur"
    assert resolve_option_name("blur", names) is None


def test_segment_plan_covers_the_video_in_order() -> None:
    plan = plan_segments(600.0, 120.0)
    assert len(plan) == 5
    assert plan[0][0] == 0.0 and plan[-1][1] == float("inf")
    assert all(a[1] == b[0] for a, b in zip(plan, plan[1:]))
    assert plan_segments(150.0, 120.0) == [(0.0, float("inf"))]  # < 1.5x: not worth a split
    assert len(plan_segments(185.0, 120.0)) == 2
    assert plan_segments(float("nan"), 60.0) == [(0.0, float("inf"))]


def test_auto_split_balances_flights_over_workers() -> None:
    from tarspot.batch.segments import _lpt_makespan, auto_pieces, plan_pieces

    # three equal flights on two workers: one of them in halves (tasks 1, 1, 1/2, 1/2 = 1.5
    # flights per worker), not all three (the same balance with three extra setups)
    assert auto_pieces([60, 60, 60], 2) == [2, 1, 1]
    assert auto_pieces([600], 2) == [2]  # one long video: one half per worker
    assert auto_pieces([600], 4) == [4]
    assert auto_pieces([60, 60], 2) == [1, 1]  # already balanced: a split only adds overhead
    assert auto_pieces([60] * 4, 2) == [1] * 4
    assert auto_pieces([100, 20], 2) == [2, 2]  # 55 + 15 on each worker instead of 100 | 20
    assert auto_pieces([20, 100], 2) == [2, 2]
    assert auto_pieces([60, 60, 60], 1) == [1, 1, 1]
    assert auto_pieces([float("nan"), 0.0], 4) == [1, 1]  # unknown lengths are never split
    assert auto_pieces([], 4) == []
    # splitting stops where the per-segment overhead outweighs the balance
    assert auto_pieces([10, 10, 10], 2, overhead_s=20.0) == [1, 1, 1]
    assert _lpt_makespan([5, 4, 3, 3, 3], 2) == 10.0  # LPT: 5+3+... (optimum 9, LPT is greedy)
    assert plan_pieces(90.0, 3, start_s=1.0) == [(1.0, 31.0), (31.0, 61.0), (61.0, float("inf"))]
    assert plan_pieces(90.0, 1) == [(0.0, float("inf"))]


def test_segment_boundaries_snap_to_keyframes() -> None:
    from tarspot.batch.segments import snap_to_keyframes

    plan = plan_segments(60.0, 20.0)  # edges 0, 20, 40, inf
    kf = [0.0, 9.6, 19.2, 28.8, 38.4, 48.0, 57.6]
    snapped = snap_to_keyframes(plan, kf)
    assert snapped == [(0.0, 19.2), (19.2, 38.4), (38.4, float("inf"))]
    # far from any keyframe (> a quarter segment): the boundary stays
    assert snap_to_keyframes(plan, [0.0, 50.0]) == plan
    assert snap_to_keyframes(plan, []) == plan


def test_task_thread_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    from tarspot.batch.tasks import THREADS_ENV, build_options, task_threads

    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert task_threads() is None  # not in a Dask worker: analyze's own defaults
    assert task_threads(in_worker=True) == 1  # one task per worker thread, one core each
    monkeypatch.setenv(THREADS_ENV, "3")
    assert task_threads(in_worker=True) == 3 and task_threads() == 3
    monkeypatch.setenv(THREADS_ENV, "0")
    assert task_threads(in_worker=True) is None  # no limit
    monkeypatch.setenv(THREADS_ENV, "many")
    assert task_threads(in_worker=True) == 1  # ignored (with a warning)
    from tarspot.batch.manifest import FlightSpec

    spec = FlightSpec(flight_id="a", videos=(Path("v.mp4"),), log=Path("l.bin"))
    monkeypatch.setenv(THREADS_ENV, "2")
    o = build_options(spec, Path("out"))
    assert (o.threads, o.workers) == (2, 2)  # two cores: decode ahead in a second thread
    monkeypatch.setenv(THREADS_ENV, "1")
    o = build_options(spec, Path("out"))
    assert (o.threads, o.workers) == (1, 1)


def test_tail_tasks_use_the_idle_slots_threads(monkeypatch: pytest.MonkeyPatch) -> None:
    from tarspot.batch.segments import tail_thread_scales
    from tarspot.batch.tasks import THREADS_ENV, build_options

    # three equal flights on two slots: two run side by side, the third alone -> both slots
    assert tail_thread_scales([60, 60, 60], 2) == [1, 1, 2]
    assert tail_thread_scales([60] * 4, 2) == [1] * 4  # full rounds: one slot each
    assert tail_thread_scales([180], 2) == [2]  # a lone flight
    assert tail_thread_scales([90, 90], 2) == [1, 1]  # a video split in two
    assert tail_thread_scales([60, 60, 30, 30], 2) == [1, 1, 1, 1]
    assert tail_thread_scales([60] * 5, 4) == [1, 1, 1, 1, 4]
    assert tail_thread_scales([60, 60, 60], 1) == [1, 1, 1]
    from tarspot.batch.manifest import FlightSpec

    spec = FlightSpec(flight_id="a", videos=(Path("v.mp4"),), log=Path("l.bin"))
    monkeypatch.setenv(THREADS_ENV, "1")
    o = build_options(spec, Path("out"), thread_scale=2)
    assert (o.threads, o.workers) == (min(2, len(os.sched_getaffinity(0))), 2 if
                                      len(os.sched_getaffinity(0)) > 1 else 1)
