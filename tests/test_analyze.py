"""End to end: a synthetic survey (real log writer, ray-cast frames, H.264) through analyze."""

from __future__ import annotations

import json
import math
import pickle
import re
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest
from test_analyze_support import build_survey, nearest_dist, truth_cell_fraction
from test_export import check_rfc7946

from tarspot import detect as D
from tarspot.errors import InputError, NoOverlapError, OutputExistsError
from tarspot.pipeline import CHECKPOINT_DIR, OUTPUT_FILES, AnalyzeOptions, analyze


@pytest.fixture(scope="session")
def survey(tmp_path_factory):
    return build_survey(tmp_path_factory.mktemp("survey"))


def opts(out, **kw):
    base = dict(out_dir=str(out), sync="manual", time_offset_s=5.0)
    base.update(kw)
    return AnalyzeOptions(**base)


@pytest.fixture(scope="session")
def result(survey, tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "out"
    return analyze(survey.video, survey.log, opts(out))


def test_accuracy_on_synthetic_survey(survey, result):
    s = result.suspects
    truth = survey.plants_ne
    # which plants were flown over (their centre inside at least one footprint)
    d_truth = nearest_dist(truth, s[["north_m", "east_m"]].to_numpy())
    recall = np.mean(d_truth <= 1.0)
    d_susp = nearest_dist(s[["north_m", "east_m"]].to_numpy(), truth)
    precision = np.mean(d_susp <= 1.0)
    assert recall >= 0.9 and precision >= 0.8, (recall, precision)
    # the log is the truth here, so the error is the georeferencing error alone
    gps_sigma = 1.27
    assert np.median(d_truth) <= 2 * gps_sigma
    assert np.median(d_truth) < 0.3
    assert (s.sigma_m > 1.0).all()  # uncertainty reflects the assumed GNSS error, not the spread
    # infected cells against the texture truth, over cells the survey observed well
    g = result.grid
    grid = D.GridSpec(cell_m=5.0)
    tf = truth_cell_fraction(survey, grid)
    seen = g[g.observed_frac >= 0.5]
    truth_inf = np.array([tf.get((i, j), 0.0) >= 0.002 for i, j in zip(seen.cell_i, seen.cell_j)])
    pred_inf = (seen.severity >= 1).to_numpy()
    tp = np.sum(truth_inf & pred_inf)
    cell_recall = tp / max(truth_inf.sum(), 1)
    cell_precision = tp / max(pred_inf.sum(), 1)
    assert truth_inf.sum() >= 5
    assert cell_recall >= 0.8 and cell_precision >= 0.7, (cell_recall, cell_precision)
    # dry share per cell tracks the truth
    tfr = np.array([tf.get((i, j), 0.0) for i, j in zip(seen.cell_i, seen.cell_j)])
    assert np.corrcoef(tfr, seen.dry_frac)[0, 1] > 0.9
    assert result.summary["suspects"] == len(s) and result.summary["infected_cells"] >= 5


def test_every_output_valid(result):
    pyogrio = pytest.importorskip("pyogrio")
    out = result.out_dir
    for name in OUTPUT_FILES:
        assert (out / name).is_file(), name
        assert (out / name).stat().st_mode & 0o044, f"{name} is private"
    for name in ("suspects.geojson", "grid.geojson", "track.geojson", "footprints.geojson"):
        obj = check_rfc7946(out / name)
        meta, *_ = pyogrio.raw.read(out / name)
        assert "4326" in meta["crs"]
        assert len(obj["features"]) > 0, name
    grid = json.loads((out / "grid.geojson").read_text())
    p0 = grid["features"][0]["properties"]
    for k in ("observed_m2", "dry_m2", "dry_frac", "severity", "n_looks", "observed_frac", "n_suspects"):
        assert k in p0
    for name in ("suspects.csv", "detections.csv"):
        meta, _, geom, fields = pyogrio.raw.read(out / name)
        assert all(g is not None for g in geom) and len(geom) > 0
        assert meta["crs"] is not None
    det = pd.read_csv(out / "detections.csv")
    for c in ("lat", "lon", "WKT", "area_m2", "dry_frac", "sigma_m", "frame_index", "t_video_s",
              "bbox_u0_px", "utc"):
        assert c in det.columns
    frames = pd.read_csv(out / "frames.csv")
    for c in ("t_video_s", "t_log_s", "lat_deg", "roll_rad", "blur_varlap", "blur_ratio",
              "score_lab", "score_rgb", "score_hsv", "score_ycbcr", "status"):
        assert c in frames.columns
    assert set(frames.status) <= {"kept", "thinned", "blurred", "no_pose"}
    assert (frames.status == "kept").sum() == result.summary["frames_kept"]
    kept = frames[frames.status == "kept"]
    assert kept.score_lab.notna().all()
    q = json.loads((out / "quality.json").read_text())
    assert q["tables"]["table2"][0][0] == "Performance Index"
    assert q["quality"]["tracking_source"].startswith("logged setpoints")
    root = ET.parse(out / "suspects.kml").getroot()
    assert len(root.findall(".//{http://www.opengis.net/kml/2.2}Placemark")) == len(result.suspects)
    assert not (out / CHECKPOINT_DIR).exists()


def test_report_offline_and_complete(result):
    html = (result.out_dir / "report.html").read_text(encoding="utf-8")
    assert "<script" not in html and "<link" not in html
    assert not re.search(r"(src|href)\s*=\s*['\"]?(https?:)?//", html)
    assert "url(" not in html
    svgs = re.findall(r"<svg.*?</svg>", html, re.S)
    assert len(svgs) >= 4
    for svg in svgs:
        ET.fromstring(svg)  # well-formed
    assert 'class="scalebar"' in html and 'class="north"' in html
    assert "Error signals" in html and "Blur over time" in html and "Score along the track" in html
    assert html.count("data:image/jpeg;base64,") >= min(10, len(result.suspects))
    assert "IAEx" in html and "J_τ_φ" in html


def test_refuses_overwrite_and_cli_exit_code(survey, result):
    with pytest.raises(OutputExistsError):
        analyze(survey.video, survey.log, opts(result.out_dir))
    from tarspot.cli.main import main

    with pytest.raises(SystemExit) as e:
        main(["-q", "analyze", str(survey.video), str(survey.log), "--out", str(result.out_dir),
              "--sync", "manual", "--time-offset", "5"])
    assert e.value.code == 2


def test_cli_json_summary(survey, tmp_path, capsys):
    from tarspot.cli.main import main

    with pytest.raises(SystemExit) as e:
        main(["-q", "analyze", str(survey.video), str(survey.log), "--out", str(tmp_path / "o"),
              "--sync", "manual", "--time-offset", "5", "--json", "--every", "0.5", "--no-report",
              "--workers", "1", "--threads", "1"])
    assert e.value.code == 0
    s = json.loads(capsys.readouterr().out)
    assert s["suspects"] >= 8 and s["out_dir"] == str(tmp_path / "o")
    assert not (tmp_path / "o" / "report.html").exists()


class Boom(Exception):
    pass


def test_interrupt_leaves_no_outputs_and_resume_continues(survey, result, tmp_path):
    out = tmp_path / "o"
    calls = []

    def stop_halfway(done, total, unit):
        calls.append(done)
        if done >= total // 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        analyze(survey.video, survey.log, opts(out), progress=stop_halfway)
    assert not any((out / f).exists() for f in OUTPUT_FILES)
    assert list((out / CHECKPOINT_DIR).glob("*.pkl"))
    seen = []
    r = analyze(survey.video, survey.log, opts(out), progress=lambda d, t, u: seen.append(d))
    assert seen[0] > 0  # resumed, not restarted
    assert len(r.suspects) == len(result.suspects)
    a = r.suspects.sort_values(["north_m"]).reset_index(drop=True)
    b = result.suspects.sort_values(["north_m"]).reset_index(drop=True)
    assert np.allclose(a[["north_m", "east_m"]], b[["north_m", "east_m"]], atol=0.05)
    assert not (out / CHECKPOINT_DIR).exists()


def test_no_attitude_assumes_nadir_with_larger_uncertainty(survey, result, tmp_path):
    from tarspot.logs import read_flight, write_flight

    fl = read_flight(survey.log)
    log2 = write_flight(fl.replace(attitude=fl.attitude.iloc[0:0]), tmp_path / "noatt.ulg")
    r = analyze(survey.video, log2, opts(tmp_path / "o", thumbnails=0, report=False))
    assert any("attitude" in w for w in r.summary["warnings"])
    assert r.summary["attitude"] == "assumed nadir"
    assert r.suspects.sigma_m.median() > result.suspects.sigma_m.median() + 0.5
    d = nearest_dist(survey.plants_ne, r.suspects[["north_m", "east_m"]].to_numpy())
    assert np.median(d) < 3.0


def test_no_setpoints_tracking_unavailable_rest_runs(survey, tmp_path):
    from tarspot.logs import read_flight, write_flight

    fl = read_flight(survey.log)
    log2 = write_flight(fl.replace(setpoints=fl.setpoints.iloc[0:0]), tmp_path / "nosp.bin")
    r = analyze(survey.video, log2, opts(tmp_path / "o", every_s=0.5))
    assert r.quality.tracking == () and "unavailable" in r.quality.tracking_note
    assert "unavailable" in (tmp_path / "o" / "report.html").read_text()
    assert r.summary["suspects"] >= 8
    # the paper's circle as explicit reference still scores the flight
    r2 = analyze(survey.video, log2, opts(tmp_path / "o2", every_s=0.5, report=False,
                                          reference="circle:r=5,period=360,z=12"))
    assert len(r2.quality.tracking) == 3 and r2.quality.axis("down").iae_m_s > 0


def test_no_overlap_names_both_spans(survey, tmp_path):
    with pytest.raises(NoOverlapError) as e:
        analyze(survey.video, survey.log, opts(tmp_path / "o", time_offset_s=5000.0))
    msg = str(e.value)
    assert msg.count(" to ") >= 2 or msg.count("..") >= 2


def test_options_picklable_and_validated():
    o = AnalyzeOptions(every_s=1.0, severity_limits=(0.01, 0.02, 0.05))
    assert pickle.loads(pickle.dumps(o)) == o
    for bad in (dict(every_s=1.0, distance_m=2.0), dict(max_blur=-1), dict(cell_m=0),
                dict(grid_align="diagonal"), dict(severity_limits=(0.1, 0.05, 0.2)),
                dict(overlap=1.5)):
        with pytest.raises(InputError):
            AnalyzeOptions(**bad).validated()
    assert math.isclose(float(__import__("tarspot.pipeline", fromlist=["x"]).grid_azimuth_spec("30")),
                        math.radians(30))


def test_corrupt_frames_are_skipped_and_counted(survey, tmp_path):
    import random

    data = bytearray(survey.video.read_bytes())
    rnd = random.Random(1)
    for k in range(5):  # damage the compressed data in five places (the index stays intact)
        off = int(len(data) * (0.3 + 0.1 * k))
        data[off:off + 3000] = bytes(rnd.getrandbits(8) for _ in range(3000))
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(bytes(data))
    r = analyze(bad, survey.log, opts(tmp_path / "o", every_s=0.5, thumbnails=2))
    assert r.summary["frames_failed"] > 0 and r.quality.frames_failed == r.summary["frames_failed"]
    assert "failed to decode" in (tmp_path / "o" / "report.html").read_text()
    assert r.summary["suspects"] >= 5


def test_thread_budget_one_gives_the_same_results(survey, result, tmp_path):
    """threads=1 (what tarspot batch runs per Dask worker): OpenCV and numba capped while it
    runs, restored after, and the outputs equal the all-cores run's."""
    import cv2
    import numba

    before = (cv2.getNumThreads(), numba.get_num_threads())
    seen = []

    def progress(done, total, unit):
        seen.append((cv2.getNumThreads(), numba.get_num_threads()))

    r = analyze(survey.video, survey.log, opts(tmp_path / "o", threads=1), progress=progress)
    assert len(seen) > 3 and set(seen) == {(1, 1)}
    assert (cv2.getNumThreads(), numba.get_num_threads()) == before
    pd.testing.assert_frame_equal(r.suspects, result.suspects)
    pd.testing.assert_frame_equal(r.grid, result.grid)
    for name in ("frames.csv", "detections.csv", "suspects.geojson", "grid.geojson"):
        assert (r.out_dir / name).read_bytes() == (result.out_dir / name).read_bytes(), name
    with pytest.raises(InputError):
        AnalyzeOptions(threads=0).validated()


def test_decoding_started_on_a_wrong_candidate_guess_restarts(survey, tmp_path):
    """analyze starts decoding before the log is read, guessing that the log covers the whole
    video; when it does not (here the video's first seconds precede the log), what was decoded
    is dropped and the outputs equal those of a run that never guessed (workers=1)."""
    from tarspot import pipeline as P
    from tarspot.video import open_video

    o = opts(tmp_path / "a", time_offset_s=-2.0, every_s=0.5, thumbnails=2)
    guess = P._guess_candidates(open_video(survey.video), o)
    a = analyze(survey.video, survey.log, o)
    b = analyze(survey.video, survey.log, opts(tmp_path / "b", time_offset_s=-2.0, every_s=0.5, thumbnails=2,
                                               workers=1))
    frames = pd.read_csv(a.out_dir / "frames.csv")
    assert frames["t_video_s"].min() >= 1.9 and guess.min() < 0.1  # the guess was wrong
    for name in ("frames.csv", "detections.csv", "grid.geojson", "suspects.geojson"):
        assert (a.out_dir / name).read_bytes() == (b.out_dir / name).read_bytes(), name
    assert a.summary["frames_failed"] == b.summary["frames_failed"] == 0


def test_resume_after_an_interrupt_gives_the_uninterrupted_outputs(survey, result, tmp_path):
    """Kept frames are segmented on two threads and checkpointed in order: bins still in flight
    when the run is interrupted are not checkpointed, and the resumed run's outputs equal an
    uninterrupted run's byte for byte."""
    out = tmp_path / "o"

    def stop_at_a_third(done, total, unit):
        if done >= total // 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        analyze(survey.video, survey.log, opts(out), progress=stop_at_a_third)
    seen = []
    r = analyze(survey.video, survey.log, opts(out), progress=lambda d, t, u: seen.append(d))
    assert 0 < seen[0] < seen[-1]
    for name in ("frames.csv", "detections.csv", "suspects.csv", "grid.geojson", "footprints.geojson"):
        assert (r.out_dir / name).read_bytes() == (result.out_dir / name).read_bytes(), name


def test_analyze_imports_no_heavy_optional_module(survey, tmp_path):
    """numba (0.4-0.7 s of start-up), dask/distributed and plotting libraries stay out of an
    analyze run (a fresh process: other tests may have imported them here)."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "from tarspot.pipeline import AnalyzeOptions, analyze\n"
        f"analyze({str(survey.video)!r}, {str(survey.log)!r}, AnalyzeOptions(out_dir={str(tmp_path / 'o')!r}, "
        "sync='manual', time_offset_s=5.0, every_s=1.0, thumbnails=1))\n"
        "print(' '.join(m for m in ('numba', 'llvmlite', 'dask', 'distributed', 'matplotlib', 'PIL')"
        " if m in sys.modules))\n"
    )
    r = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "", r.stdout
