"""`tarspot segment` and `tarspot calibrate` end to end: real files, real decoders, bad input."""

from __future__ import annotations

import base64
import csv
import json
import subprocess
import sys
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
import test_color

from tarspot.cli.main import main
from tarspot.color import LutSegmenter, frame_scores, load_thresholds, paper_sets
from tarspot.color.thresholds import to_createmask


@pytest.fixture(scope="session")
def lut_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return test_color.shared_lut_cache(tmp_path_factory)


@pytest.fixture(autouse=True)
def _cache(lut_cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The commands find the run's paper-set table (built once, see tests/test_color.py)."""
    test_color.shared_segmenter(lut_cache)
    monkeypatch.setenv("TARSPOT_CACHE_DIR", str(lut_cache))


def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as e:
        main(["-q", *args])
    out = capsys.readouterr()
    code = e.value.code if isinstance(e.value.code, int) else 1
    return code, out.out, out.err


def field_image(h: int = 240, w: int = 320, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (60, 130, 45)
    for _ in range(12):
        y, x = rng.integers(0, h - 30), rng.integers(0, w - 30)
        img[y : y + rng.integers(8, 30), x : x + rng.integers(8, 30)] = rng.choice(
            [(190, 160, 90), (150, 110, 60), (110, 90, 75)]
        )
    noise = rng.integers(-10, 11, img.shape)
    return np.clip(img.astype(int) + noise, 0, 255).astype(np.uint8)


def write_rgb(path: Path, rgb: np.ndarray) -> Path:
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return path


def read_rgb(path: Path) -> np.ndarray:
    return cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def test_segment_image_outputs_match_reference(tmp_path: Path, capsys) -> None:
    img = field_image()
    src = write_rgb(tmp_path / "plot 1.png", img)
    out = tmp_path / "out"
    code, stdout, err = run(["segment", str(src), "--out", str(out), "--format", "png"], capsys)
    assert code == 0, err
    assert "segmented 1 frame" in stdout
    seg = LutSegmenter(paper_sets())
    masks = seg.masks(img)
    for name, m in masks.items():
        saved = cv2.imread(str(out / f"plot_1_{name}_mask.png"), cv2.IMREAD_UNCHANGED)
        assert saved.dtype == np.uint8 and saved.ndim == 2
        assert np.array_equal(saved > 0, m) and set(np.unique(saved)) <= {0, 255}
        fig = read_rgb(out / f"plot_1_{name}.png")
        assert np.array_equal(fig[~m], np.zeros(((~m).sum(), 3), np.uint8))
        assert np.array_equal(fig[m], img[m])
    mont = cv2.imread(str(out / "plot_1_montage.png"))
    assert mont is not None and mont.shape[1] > 2 * img.shape[1]
    with open(out / "scores.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 1
    sc = frame_scores(masks, img)
    for name in masks:
        assert float(rows[0][f"{name}_frac"]) == pytest.approx(sc[f"{name}_frac"], rel=1e-5)
        assert int(rows[0][f"{name}_px"]) == sc[f"{name}_px"]
    assert float(rows[0]["veg_frac"]) == pytest.approx(sc["veg_frac"], rel=1e-5)
    assert float(rows[0]["varlap"]) > 0
    # no overwrite without --overwrite; with it, fine
    code, _, err = run(["segment", str(src), "--out", str(out)], capsys)
    assert code == 2 and "exists" in err
    code, _, err = run(
        ["segment", str(src), "--out", str(out), "--overwrite", "--no-images"], capsys
    )
    assert code == 0, err


def test_segment_with_createmask_and_space_filter(tmp_path: Path, capsys) -> None:
    img = field_image(seed=3)
    (tmp_path / "imgs").mkdir()
    src = write_rgb(tmp_path / "imgs" / "a.png", img)
    d = tmp_path / "matlab"
    d.mkdir()
    for i, s in enumerate(paper_sets()):
        (d / f"{i}_{s.space}.m").write_text(to_createmask(s))
    out = tmp_path / "o"
    code, _, err = run(
        [
            "segment",
            str(src),
            "-t",
            str(d / "3_lab.m"),
            "-t",
            str(d / "3_lab.m"),
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 2 and "unique" in err  # the same set twice
    code, _, err = run(
        [
            "segment",
            str(src),
            "-t",
            str(d),
            "--out",
            str(out),
            "--open-px",
            "1",
            "--min-area-px",
            "5",
        ],
        capsys,
    )
    assert code == 0, err
    names = sorted(p.name for p in out.glob("*_mask.png"))
    assert names == [
        "a_0_rgb_mask.png",
        "a_1_hsv_mask.png",
        "a_2_ycbcr_mask.png",
        "a_3_lab_mask.png",
    ]
    ref = paper_sets()[3].mask(img)
    from tarspot.color import postprocess

    saved = cv2.imread(str(out / "a_3_lab_mask.png"), cv2.IMREAD_UNCHANGED) > 0
    assert np.array_equal(saved, postprocess(ref, open_px=1, min_area_px=5))
    code, _, err = run(
        [
            "segment",
            str(tmp_path / "imgs"),
            "-t",
            str(d),
            "--space",
            "hsv",
            "--out",
            str(tmp_path / "h"),
            "--min-area-m2",
            "0.0004",
            "--gsd-m",
            "0.01",
        ],
        capsys,
    )
    assert code == 0 and sorted(p.name for p in (tmp_path / "h").glob("*_mask.png")) == [
        "a_1_hsv_mask.png"
    ]


def make_video(path: Path, frames: list[np.ndarray], fps: int = 10) -> None:
    import av

    with av.open(str(path), "w") as c:
        s = c.add_stream("libx264", rate=fps)
        s.width, s.height = frames[0].shape[1], frames[0].shape[0]
        s.pix_fmt = "yuv420p"
        s.options = {"crf": "12", "g": "5"}
        for f in frames:
            for pkt in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(pkt)
        for pkt in s.encode():
            c.mux(pkt)


def test_segment_video_frames(tmp_path: Path, capsys) -> None:
    from tarspot.video.reader import open_video

    frames = [field_image(96, 128, seed=i) for i in range(12)]
    vid = tmp_path / "clip.mp4"
    make_video(vid, frames)
    out = tmp_path / "v"
    code, _, err = run(
        ["segment", str(vid), "--frames", "0,4-8:4", "--out", str(out), "--space", "lab"], capsys
    )
    assert code == 0, err
    with open(out / "scores.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["frame_index"]) for r in rows] == [0, 4, 8]
    assert [float(r["t_s"]) for r in rows] == pytest.approx([0.0, 0.4, 0.8], abs=1e-3)
    decoded = {f.index: f.image for f in open_video(vid).frames(indices=[0, 4, 8])}
    seg = LutSegmenter([paper_sets()[3]])
    for idx, img in decoded.items():
        saved = cv2.imread(str(out / f"clip_f{idx:06d}_lab_mask.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(saved > 0, seg.masks(img)["lab"])
    code, _, err = run(
        ["segment", str(vid), "--every", "0.5", "--out", str(tmp_path / "e"), "--no-images"], capsys
    )
    assert code == 0, err
    with open(tmp_path / "e" / "scores.csv", newline="") as fh:
        idx = [int(r["frame_index"]) for r in csv.DictReader(fh)]
    assert len(idx) >= 2 and idx == sorted(set(idx))  # which frames: the reader's sampling rule


def test_segment_bad_input_exit_2_nothing_written(tmp_path: Path, capsys) -> None:
    good = write_rgb(tmp_path / "good.png", field_image())
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(b"\x00garbage" * 50)
    out = tmp_path / "out"
    for args, needle in [
        ([str(good), str(bad)], "not a readable image"),
        ([str(good), str(tmp_path / "missing.png")], "no such file"),
        ([str(good), "--frames", "5-1"], "bad range"),
    ]:
        code, _, err = run(["segment", *args, "--out", str(out)], capsys)
        assert code == 2 and needle in err, err
        assert not out.exists()
    fake = tmp_path / "fake.mp4"
    fake.write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"\x00" * 64)
    code, _, err = run(["segment", str(good), str(fake), "--out", str(out)], capsys)
    assert code == 2 and "fake.mp4" in err and not out.exists()
    code, _, err = run(["segment", str(good), "--min-area-m2", "0.01", "--out", str(out)], capsys)
    assert code == 2 and "--gsd-m" in err and not out.exists()
    bad_toml = tmp_path / "bad.toml"
    bad_toml.write_text('space = "lab"\n[bounds]\nL = [38, 120]\na = [0, 1]\nb = [0, 1]\n')
    code, _, err = run(["segment", str(good), "-t", str(bad_toml), "--out", str(out)], capsys)
    assert code == 2 and "bad.toml" in err and "outside [0, 100]" in err and not out.exists()
    minmax = tmp_path / "mm.toml"
    minmax.write_text('space = "rgb"\n[bounds]\nR = [200, 100]\nG = [0, 255]\nB = [0, 255]\n')
    code, _, err = run(["segment", str(good), "-t", str(minmax), "--out", str(out)], capsys)
    assert code == 2 and "min 200 > max 100" in err and not out.exists()
    cm = tmp_path / "createMask.m"
    cm.write_text(to_createmask(paper_sets()[1]).replace("channel3Max = 0.944;\n", ""))
    code, _, err = run(["segment", str(good), "-t", str(cm), "--out", str(out)], capsys)
    assert code == 2 and "channel3Max" in err and not out.exists()
    # the real console script: one line on stderr, exit 2, no traceback
    r = subprocess.run(
        [sys.executable, "-m", "tarspot", "segment", str(bad), "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "Traceback" not in r.stderr
    assert not out.exists()


def labelled_pair(tmp_path: Path, seed: int = 0, n: int = 256) -> tuple[Path, Path, np.ndarray]:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (n, n, 3), dtype=np.uint8)
    mask = paper_sets()[3].mask(img)
    ip = write_rgb(tmp_path / f"img{seed}.png", img)
    mp = tmp_path / f"mask{seed}.png"
    cv2.imwrite(str(mp), mask.astype(np.uint8) * 255)
    return ip, mp, img


def test_calibrate_pairs_writes_usable_sets(tmp_path: Path, capsys) -> None:
    ip, mp, _ = labelled_pair(tmp_path, 0)
    vp, vm, _ = labelled_pair(tmp_path, 1, 200)
    out = tmp_path / "th"
    code, stdout, err = run(
        [
            "calibrate",
            "--pair",
            str(ip),
            str(mp),
            "--validate",
            str(vp),
            str(vm),
            "--name",
            "f7",
            "--out",
            str(out),
            "--createmask",
            "--json",
        ],
        capsys,
    )
    assert code == 0, err
    doc = json.loads(stdout)
    by = {s["space"]: s for s in doc["sets"]}
    assert by["lab"]["train"]["f1"] == 1.0 and by["lab"]["validate"]["f1"] > 0.97
    assert by["rgb"]["validate"]["f1"] < by["lab"]["validate"]["f1"]
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"f7_{s}.toml" for s in ("rgb", "hsv", "ycbcr", "lab")]
        + [f"createMask_f7_{s}.m" for s in ("rgb", "hsv", "ycbcr", "lab")]
    )
    lab = load_thresholds(out / "f7_lab.toml")
    assert lab.name == "f7_lab" and lab.space == "lab"
    assert load_thresholds(out / "createMask_f7_lab.m").key() == lab.key()
    # the written set segments the validation image like the truth
    img = read_rgb(vp)
    assert np.mean(lab.mask(img) == paper_sets()[3].mask(img)) > 0.999
    code, stdout, _ = run(
        [
            "calibrate",
            "--pair",
            str(ip),
            str(mp),
            "--space",
            "lab",
            "--name",
            "only",
            "--out",
            str(out),
        ],
        capsys,
    )
    assert code == 0 and (out / "only.toml").exists() and "only" in stdout and "train_F1" in stdout


def test_calibrate_labelme_and_video_frame(tmp_path: Path, capsys) -> None:
    img = np.zeros((120, 160, 3), np.uint8)
    img[:] = (60, 130, 45)
    img[20:60, 30:90] = (190, 160, 90)  # dry patch
    img[80:110, 100:150] = (200, 170, 100)  # another, labelled "ignore"
    ok, png = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    doc = {
        "version": "5.4.1",
        "flags": {},
        "imagePath": "frame.png",
        "imageData": base64.b64encode(png.tobytes()).decode(),
        "imageHeight": 120,
        "imageWidth": 160,
        "shapes": [
            {
                "label": "dry",
                "points": [[30, 20], [89, 59]],
                "shape_type": "rectangle",
                "flags": {},
            },
            {
                "label": "ignore",
                "points": [[100, 80], [149, 80], [149, 109], [100, 109]],
                "shape_type": "polygon",
                "flags": {},
            },
        ],
    }
    lm = tmp_path / "frame.json"
    lm.write_text(json.dumps(doc))
    code, stdout, err = run(
        [
            "calibrate",
            "--labelme",
            str(lm),
            "--space",
            "rgb",
            "--name",
            "lm",
            "--out",
            str(tmp_path),
            "--json",
        ],
        capsys,
    )
    assert code == 0, err
    res = json.loads(stdout)["sets"][0]
    assert res["train"]["f1"] == 1.0
    s = load_thresholds(tmp_path / "lm.toml")
    assert s.mask(np.array([[[190, 160, 90], [60, 130, 45]]], np.uint8)).tolist() == [[True, False]]
    # a frame of a video as the training image
    vid = tmp_path / "v.mp4"
    make_video(vid, [img] * 6)
    mp = tmp_path / "m.png"
    m = np.zeros((120, 160), np.uint8)
    m[22:58, 32:88] = 255
    cv2.imwrite(str(mp), m)
    code, stdout, err = run(
        [
            "calibrate",
            "--pair",
            f"{vid}@3",
            str(mp),
            "--space",
            "lab",
            "--name",
            "vf",
            "--out",
            str(tmp_path),
            "--dry-run",
        ],
        capsys,
    )
    assert code == 0, err and not (tmp_path / "vf.toml").exists()


def test_calibrate_import_createmask(tmp_path: Path, capsys) -> None:
    cm = tmp_path / "createMask.m"
    cm.write_text(to_createmask(paper_sets()[2]))
    ip, mp, _ = labelled_pair(tmp_path, 2, 128)
    code, stdout, err = run(
        [
            "calibrate",
            "--import",
            str(cm),
            "--pair",
            str(ip),
            str(mp),
            "--name",
            "mat",
            "--out",
            str(tmp_path / "t"),
        ],
        capsys,
    )
    assert code == 0, err
    assert load_thresholds(tmp_path / "t" / "mat.toml").key() == paper_sets()[2].key()
    assert "train_F1" in stdout


def test_calibrate_bad_input(tmp_path: Path, capsys) -> None:
    ip, mp, img = labelled_pair(tmp_path, 0, 64)
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((32, 64), np.uint8))
    empty = tmp_path / "empty.png"
    cv2.imwrite(str(empty), np.zeros((64, 64), np.uint8))
    garbage = tmp_path / "g.png"
    garbage.write_bytes(b"nope")
    out = tmp_path / "o"
    for args, needle in [
        (["--pair", str(ip), str(small)], "mask is 64x32 but its image is 64x64"),
        (["--pair", str(ip), str(empty)], "no positive"),
        (["--pair", str(garbage), str(mp)], "not a readable image"),
        (
            ["--pair", str(ip), str(mp), "--validate", str(ip), str(tmp_path / "none.png")],
            "no such file",
        ),
        ([], "nothing to calibrate"),
    ]:
        code, _, err = run(["calibrate", *args, "--out", str(out)], capsys)
        assert code == 2 and needle in err, (args, err)
        assert not out.exists()


def _can_build_wheels_offline() -> bool:
    import importlib.util

    import setuptools

    major, minor = (int(x) for x in setuptools.__version__.split(".")[:2])
    return importlib.util.find_spec("wheel") is not None or (major, minor) >= (70, 1)


def test_wheel_ships_threshold_files(tmp_path: Path) -> None:
    """The shipped sets reach installs: thresholds/ via the tarspot/data/thresholds symlink.

    Builds a copy of the project (no network: no build isolation). With bdist_wheel available it
    builds a real wheel and reads the zip; otherwise (setuptools < 70.1 without ``wheel``) it runs
    setuptools' build_py, which assembles the same package files a wheel is made from.
    """
    import shutil

    root = Path(__file__).resolve().parents[1]
    src = tmp_path / "src"
    src.mkdir()
    for f in ("pyproject.toml", "README.md"):
        shutil.copy2(root / f, src / f)
    shutil.copytree(root / "thresholds", src / "thresholds")
    shutil.copytree(
        root / "tarspot",
        src / "tarspot",
        symlinks=True,
        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"),
    )
    assert (src / "tarspot" / "data" / "thresholds").is_symlink()
    if _can_build_wheels_offline():
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "wheel",
                str(src),
                "--no-deps",
                "--no-build-isolation",
                "-q",
                "-w",
                str(tmp_path / "dist"),
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr[-2000:]
        (whl,) = (tmp_path / "dist").glob("tarspot-*.whl")
        with zipfile.ZipFile(whl) as z:
            contents = {n: z.read(n) for n in z.namelist() if n.startswith("tarspot/data/")}
    else:
        r = subprocess.run(
            [
                sys.executable,
                "-c",
                "from setuptools import setup; setup()",
                "-q",
                "build_py",
                "--build-lib",
                str(tmp_path / "lib"),
            ],
            cwd=src,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert r.returncode == 0, r.stderr[-2000:]
        lib = tmp_path / "lib"
        contents = {
            str(p.relative_to(lib)): p.read_bytes()
            for p in (lib / "tarspot" / "data").rglob("*")
            if p.is_file()
        }
    for f in ("rgb", "hsv", "ycbcr", "lab"):
        member = f"tarspot/data/thresholds/{f}.toml"
        assert member in contents, sorted(contents)
        assert b"tarspot_thresholds = 1" in contents[member]
