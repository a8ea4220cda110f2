"""The bundled sample survey: present, small, readable; its generator is deterministic."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import av
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_data"


def _load_maker():
    spec = importlib.util.spec_from_file_location("make_sample", SAMPLE / "make_sample.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _frames(path: Path) -> list[np.ndarray]:
    with av.open(str(path)) as c:
        return [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]


def test_regenerated_sample_is_deterministic(tmp_path: Path) -> None:
    maker = _load_maker()
    kw = {"video_s": 0.7, "resolution": "320x180", "preset": "veryfast"}
    a = maker.make_sample(tmp_path / "a", **kw)
    b = maker.make_sample(tmp_path / "b", **kw)
    for name in ("flight.log", "truth.geojson", "truth_cells.geojson", "truth_frames.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    fa, fb = _frames(tmp_path / "a" / "flight.mp4"), _frames(tmp_path / "b" / "flight.mp4")
    assert len(fa) == len(fb) == a["n_frames"] == b["n_frames"] == 21
    for x, y in zip(fa, fb):
        np.testing.assert_array_equal(x, y)
    # the shortened sample is a real survey: log readable, truth parsed, camera clock as documented
    from tarspot.logs import read_flight

    flight = read_flight(tmp_path / "a" / "flight.log")
    assert len(flight.position) > 100 and flight.origin is not None
    truth = json.loads((tmp_path / "a" / "truth.geojson").read_text())
    assert truth["tarspot"]["clock_offset_s"] == maker.CLOCK_OFFSET_S
    assert truth["tarspot"]["clock_drift_ppm"] == maker.CLOCK_DRIFT_PPM
    assert len(truth["features"]) == 45


def test_bundled_sample_files() -> None:
    files = ["flight.mp4", "flight.log", "truth.geojson", "README.md"]
    for name in files:
        assert (SAMPLE / name).is_file(), name
    total = sum(p.stat().st_size for p in SAMPLE.iterdir() if p.is_file())
    assert total < 10_000_000
    with av.open(str(SAMPLE / "flight.mp4")) as c:
        v = c.streams.video[0]
        assert (v.codec_context.width, v.codec_context.height) == (1280, 720)
        duration = float(c.duration / 1e6)
        assert 30.0 <= duration <= 60.0
        assert any(s.type == "data" for s in c.streams)  # the gpmd track
    doc = json.loads((SAMPLE / "truth.geojson").read_text())
    assert doc["type"] == "FeatureCollection" and "crs" not in doc
    seen = [f for f in doc["features"] if f["properties"]["n_frames_seen"] > 0]
    assert len(seen) >= 10
    readme = (SAMPLE / "README.md").read_text()
    assert "python sample_data/make_sample.py" in readme
