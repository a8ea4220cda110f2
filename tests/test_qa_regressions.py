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
