"""A log cut at any byte reads its valid prefix (and says so) or raises a clear FormatError."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tarspot.errors import FormatError, TarspotError
from tarspot.flight import STREAMS, Flight
from tarspot.logs import EXTENSIONS, read_flight, write_flight
from tarspot.logs.synth import demo_flight


@pytest.fixture(scope="module")
def originals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[bytes, Flight]]:
    d = tmp_path_factory.mktemp("trunc")
    flight = demo_flight(8.0, rate_hz=20.0, gps_rate_hz=5.0, trigger_every_s=1.0, seed=5)
    out = {}
    for ext in EXTENSIONS:
        p = write_flight(flight, d / f"full{ext}")
        out[ext] = (p.read_bytes(), read_flight(p))
    return out


#: columns a reader joins from a second message type (PX4 thrust, ArduPilot DesYaw / ThO)
JOINED = {
    ("controls", "thrust"),
    ("setpoints", "yaw_rad"),
    ("setpoints", "east_m"),
    ("setpoints", "down_m"),
}


def check_prefix(got: Flight, full: Flight, ext: str) -> None:
    """Every stream holds the first k samples of the complete file's stream, values unchanged."""
    derived = any("derived from" in w for w in got.meta.warnings)
    for name in STREAMS:
        a, b = full.stream(name), got.stream(name)
        if derived and name == "position":
            continue
        assert len(b) <= len(a), name
        np.testing.assert_array_equal(
            b["t_s"].to_numpy(), a["t_s"].to_numpy()[: len(b)], err_msg=name
        )
        for c in b.columns:
            if c == "t_s" or c not in a.columns:
                continue
            va, vb = a[c].to_numpy(np.float64)[: len(b)], b[c].to_numpy(np.float64)
            if (name, c) in JOINED:
                # joined from another message type that the cut may have ended earlier
                lost = np.isfinite(va) & ~np.isfinite(vb)
                assert lost.sum() <= 3, (name, c, lost.sum())
                va = np.where(lost, np.nan, va)
            # MCAP may fall back from a lost tarspot channel to the foxglove pose (ENU maths)
            tol = 1e-6 if ext == ".mcap" else 0.0
            if c == "yaw_rad":
                d = (va - vb + np.pi) % (2 * np.pi) - np.pi
                assert np.nanmax(np.abs(d), initial=0) <= max(tol, 1e-12), (name, c)
            else:
                np.testing.assert_allclose(vb, va, atol=tol, rtol=0, err_msg=f"{name}.{c}")


def run_cut(
    ext: str, originals: dict[str, tuple[bytes, Flight]], cut: int, tmp: Path, caplog
) -> None:
    data, full = originals[ext]
    p = tmp / f"cut{ext}"
    p.write_bytes(data[:cut])
    caplog.clear()
    try:
        with caplog.at_level(logging.WARNING, logger="tarspot.logs"):
            got = read_flight(p)
    except TarspotError as e:
        assert isinstance(e, FormatError), type(e)
        msg = str(e)
        assert msg and "\n" not in msg.strip()
        return
    assert got.meta.bytes_total == cut
    assert got.meta.bytes_read <= cut
    if got.meta.truncated:
        assert got.meta.bytes_read < cut
        assert any("read" in w for w in got.meta.warnings)
        assert any("bytes" in r.getMessage() or "row" in r.getMessage() for r in caplog.records)
    check_prefix(got, full, ext)


@pytest.mark.parametrize("ext", list(EXTENSIONS))
def test_truncation_at_random_bytes(ext: str, originals, tmp_path_factory, caplog) -> None:
    size = len(originals[ext][0])
    tmp = tmp_path_factory.mktemp(f"cuts{ext[1:]}")

    @settings(
        max_examples=25,
        deadline=None,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
        derandomize=True,
    )
    @given(st.integers(min_value=0, max_value=size - 1))
    def prop(cut: int) -> None:
        if cut == 0:
            with pytest.raises(FormatError, match="empty"):
                p = tmp / f"zero{ext}"
                p.write_bytes(b"")
                read_flight(p)
            return
        run_cut(ext, originals, cut, tmp, caplog)

    prop()


@pytest.mark.parametrize("ext", list(EXTENSIONS))
@pytest.mark.parametrize("frac", [0.003, 0.5, 0.97])
def test_truncation_keeps_most_of_the_flight(
    ext: str, frac: float, originals, tmp_path: Path, caplog
) -> None:
    data, full = originals[ext]
    cut = int(len(data) * frac) | 1  # odd offsets land mid-message
    run_cut(ext, originals, cut, tmp_path, caplog)
    if frac > 0.9:
        got = read_flight(tmp_path / f"cut{ext}")
        assert got.meta.truncated
        # the prefix is most of the flight: a crash at 97 % loses at most one chunk / a few samples
        assert len(got.position) >= 0.8 * len(full.position)


@pytest.mark.parametrize("ext", list(EXTENSIONS))
def test_random_damage_reads_or_fails_cleanly(ext: str, originals, tmp_path_factory) -> None:
    """Overwrite a random span with random bytes: a Flight or a one-line FormatError, nothing else."""
    data = originals[ext][0]
    tmp = tmp_path_factory.mktemp(f"dmg{ext[1:]}")

    @settings(
        max_examples=15,
        deadline=None,
        derandomize=True,
        suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    )
    @given(
        st.integers(0, len(data) - 1), st.integers(1, 512), st.binary(min_size=512, max_size=512)
    )
    def prop(at: int, n: int, junk: bytes) -> None:
        damaged = data[:at] + junk[:n] + data[at + n :]
        p = tmp / f"d{ext}"
        p.write_bytes(damaged)
        try:
            got = read_flight(p)
        except TarspotError as e:
            assert isinstance(e, FormatError), type(e)
            assert str(e) and "\n" not in str(e).strip()
            return
        assert got.position["t_s"].is_monotonic_increasing
        assert len(got.position) > 0

    prop()
