"""Regressions found by QA: what a new user ran, what went wrong, and that it no longer does."""

from __future__ import annotations

import pytest

from tarspot.cli.main import main


def run(capsys, *args: str) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as e:
        main(list(args))
    out, err = capsys.readouterr()
    return int(e.value.code or 0), out, err


@pytest.mark.parametrize(
    ("opts", "needle"),
    [
        (("--resolution", "huge"), "resolution"),
        (("--resolution", "321x181"), "even"),
        (("--fps", "-3"), "--fps"),
        (("--camera", "nope"), "camera 'nope'"),
        (("--field", "nope.toml"), "field 'nope.toml'"),
        (("--chapter-s", "-1"), "--chapter-s"),
        (("--chapter-s", "5"), "GoPro file name"),
        (("--duration", "-5"), "--duration must be a positive"),  # was "overrides: duration_s ..."
    ],
)
def test_simulate_bad_video_option_fails_before_writing_the_log(tmp_path, capsys, opts, needle):
    # Was: the flight was simulated and the log written, then the renderer refused the option,
    # so the corrected rerun failed with "flight.bin exists" unless --overwrite was given.
    log = tmp_path / "flight.bin"
    code, out, err = run(
        capsys, "-q", "simulate", "--duration", "2", "--out", str(log),
        "--video", str(tmp_path / "survey.mp4"), *opts,
    )  # fmt: skip
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("tarspot: error:") and needle in lines[0], err
    assert "Traceback" not in err
    assert not log.exists()
    assert not (tmp_path / "survey.mp4").exists()


def _tiny_mp4(path) -> None:
    import av
    import numpy as np

    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=10)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        for i in range(10):
            img = np.full((48, 64, 3), 20 * i, np.uint8)
            for pkt in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)


def test_video_errors_say_what_the_file_is(tmp_path) -> None:
    # Was: "not a readable video ([Errno 1094995529] Invalid data found when processing input: ...)"
    # for a cut recording and for swapped VIDEO/LOG arguments; a PNG given as the video was
    # opened as a one-frame video and failed later with "no trigger matched a frame".
    import cv2
    import numpy as np

    from tarspot.errors import FormatError
    from tarspot.video.reader import open_video

    mp4 = tmp_path / "clip.mp4"
    _tiny_mp4(mp4)
    assert open_video(mp4).n_frames_estimate == 10
    data = mp4.read_bytes()
    moov = data.find(b"moov") - 4
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(data[:moov] if moov > 8 else data[: len(data) // 2])
    if data.find(b"moov") > data.find(b"mdat"):  # moov at the end: the cut file has no index
        with pytest.raises(FormatError, match="no 'moov' box"):
            open_video(cut)
    png = tmp_path / "frame.png"
    cv2.imwrite(str(png), np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(FormatError, match="still image, not a video"):
        open_video(png)
    log = tmp_path / "00000042.log"  # what detect_format recognises as a DataFlash text log
    log.write_text("FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns\n")
    with pytest.raises(FormatError, match=r"flight log \(dataflash-text\): give the video first"):
        open_video(log)


def test_sync_unknown_camera_fails_before_reading_the_log(tmp_path, capsys) -> None:
    # Was: the log was read and the video aligned (progress bars and all) before the typo in
    # --camera was noticed. The log here is not even a log: the camera check comes first.
    mp4 = tmp_path / "clip.mp4"
    _tiny_mp4(mp4)
    log = tmp_path / "flight.bin"
    log.write_bytes(b"not read")
    code, out, err = run(
        capsys, "sync", str(mp4), str(log), "--overlap", "0.5", "--camera", "hero9-nope",
        "--out", str(tmp_path / "frames.csv"),
    )  # fmt: skip
    assert code == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert lines == [lines[-1]] and "camera 'hero9-nope'" in lines[-1], err
    assert not (tmp_path / "frames.csv").exists()


def test_mcap_cut_inside_first_chunk_says_so(tmp_path, capsys) -> None:
    # Was: "damaged MCAP (EndOfFile: )" - an empty reason for a log cut in its first chunk.
    log = tmp_path / "short.mcap"
    code, _, _ = run(capsys, "-q", "simulate", "--duration", "2", "--out", str(log))
    assert code == 0
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.read_bytes()[: log.stat().st_size // 3])
    code, out, err = run(capsys, "info", str(cut))
    assert code == 2
    assert "before its first complete chunk" in err and "nothing readable" in err
    assert "EndOfFile: )" not in err and len(err.strip().splitlines()) == 1


def test_calibrate_refuses_existing_output_before_fitting(tmp_path, capsys, monkeypatch) -> None:
    # Was: all spaces were fitted (progress bar to 100 %) and only then "exists" was reported.
    import cv2
    import numpy as np

    import tarspot.color.calibrate as cal

    img = np.zeros((40, 40, 3), np.uint8)
    img[:, :20] = (40, 160, 40)  # green leaf (BGR)
    img[:, 20:] = (90, 170, 200)  # straw-tan dry leaf (BGR)
    mask = np.zeros((40, 40), np.uint8)
    mask[:, 20:] = 255
    cv2.imwrite(str(tmp_path / "leaf.png"), img)
    cv2.imwrite(str(tmp_path / "leaf_dry.png"), mask)
    args = ["-q", "calibrate", "--pair", str(tmp_path / "leaf.png"), str(tmp_path / "leaf_dry.png"),
            "--space", "lab", "--name", "f7", "--out", str(tmp_path / "thr")]  # fmt: skip
    code, _, err = run(capsys, *args)
    assert code == 0, err
    assert (tmp_path / "thr" / "f7.toml").exists()

    def no_fit(*a, **k):
        raise AssertionError("fitted although the output exists")

    monkeypatch.setattr(cal, "calibrate", no_fit)
    code, _, err = run(capsys, *args)
    assert code == 2 and "f7.toml exists" in err and "Traceback" not in err


def test_report_says_when_the_map_omits_suspects_and_how_many_frames_were_analyzed() -> None:
    # Was: the map silently drew only the first 200 suspects, the severity caption gave no
    # limits, and the report never said how many frames were analyzed (stdout did).
    import numpy as np
    import pandas as pd

    from tarspot import detect as D
    from tarspot import quality as Q
    from tarspot.geo.earth import Origin
    from tarspot.logs.synth import demo_flight
    from tarspot.report import render_report

    fl = demo_flight(20.0, rate_hz=20.0)
    n = 230
    rng = np.random.default_rng(1)
    sus = pd.DataFrame({"suspect_id": np.arange(1, n + 1), "lat_deg": 40.0641, "lon_deg": -88.196,
                        "north_m": rng.uniform(0, 20, n), "east_m": rng.uniform(0, 10, n),
                        "sigma_m": 2.0, "spread_m": 0.1, "n_hits": 2, "n_frames": 2,
                        "score_max": 0.3, "score_mean": 0.2, "area_m2_max": 0.02, "best_frame": 10,
                        "best_t_video_s": 1.0, "first_t_log_s": 3.0, "last_t_log_s": 4.0,
                        "status": "confirmed"})  # fmt: skip
    frames = pd.DataFrame({"t_video_s": np.arange(20) * 0.5, "blur_ratio": 1.0, "rate_rad_s": 0.1,
                           "north_m": np.arange(20.0), "east_m": 0.0, "score_lab": 0.001})  # fmt: skip
    q = Q.assess(fl, frames=frames.assign(blur_varlap=50.0, usable=True))
    html = render_report(
        summary={"video": "v.mp4", "log": "f.bin", "suspects": n, "frames_kept": 7,
                 "severity_class1_limit": 0.0024},  # fmt: skip
        quality=q, suspects=sus, detections=pd.DataFrame({"frame_index": [], "blob": []}),
        grid_df=pd.DataFrame(), grid=D.GridSpec(cell_m=5.0),
        origin=Origin(40.064, -88.196, 220.0, "wgs84"), frames=frames, footprints=[], flight=fl,
    )  # fmt: skip
    assert f"200 highest-priority of {n} suspects" in html
    assert "Class 1 starts at 0.24 % dry area" in html
    assert "frames analyzed (sharpest per ground cell)" in html
    # the blur chart also draws the body rate: its axis names both units (was "ratio" only)
    assert "ratio · rad/s" in html


def test_sync_plot_name_must_be_an_image(tmp_path, capsys) -> None:
    # Was: --plot sync.svg (or .pdf) silently wrote PNG bytes under that name.
    mp4 = tmp_path / "clip.mp4"
    _tiny_mp4(mp4)
    (tmp_path / "f.bin").write_bytes(b"not read")  # the plot name is checked before the log
    code, _, err = run(capsys, "sync", str(mp4), str(tmp_path / "f.bin"), "--no-frames",
                       "--plot", str(tmp_path / "sync.svg"))  # fmt: skip
    assert code == 2 and "use a .png or .jpg" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "sync.svg").exists()


def test_simulate_video_needs_an_mp4_name(tmp_path, capsys) -> None:
    # Was: --video survey.png wrote an MP4 under a .png name.
    code, _, err = run(capsys, "-q", "simulate", "--duration", "2", "--out",
                       str(tmp_path / "f.bin"), "--video", str(tmp_path / "survey.png"))  # fmt: skip
    assert code == 2 and "use an .mp4" in err
    assert not (tmp_path / "f.bin").exists()
