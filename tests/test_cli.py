"""The CLI's conventions: every command has --help with an example; errors are one line + code."""

from __future__ import annotations

import subprocess
import sys

import pytest
from click.testing import CliRunner

from tarspot.cli.main import COMMANDS, cli


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "tarspot", *args], capture_output=True, text=True, timeout=120
    )


def test_version() -> None:
    r = run("--version")
    assert r.returncode == 0
    assert "tarspot" in r.stdout


def test_group_help_lists_every_command() -> None:
    r = run("--help")
    assert r.returncode == 0
    for name in COMMANDS:
        assert name in r.stdout


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_help_has_example(name: str) -> None:
    result = CliRunner().invoke(cli, [name, "--help"])
    assert result.exit_code == 0, result.output
    assert "Example" in result.output
    assert f"tarspot {name}" in result.output


def test_missing_file_is_one_line_exit_2(tmp_path) -> None:
    r = run("info", str(tmp_path / "nope.log"))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0
    assert "Traceback" not in r.stderr


def test_empty_file_is_clear_error(tmp_path) -> None:
    p = tmp_path / "empty.bin"
    p.write_bytes(b"")
    r = run("info", str(p))
    assert r.returncode == 2
    assert "empty" in r.stderr
    assert "Traceback" not in r.stderr


def test_unknown_option_exit_2() -> None:
    r = run("info", "--no-such-option", "x")
    assert r.returncode == 2
    assert "Traceback" not in r.stderr


def test_help_is_fast_no_heavy_imports() -> None:
    code = (
        "import sys; from tarspot.cli.main import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "heavy = [m for m in ('cv2', 'av', 'pandas', 'numba', 'pymavlink', 'skimage', 'dask') "
        "if m in sys.modules]\nprint(heavy)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.stdout.strip().splitlines()[-1] == "[]", r.stdout


@pytest.mark.parametrize(
    "argv",
    [["info", "--bogus", "x"], ["nosuch"], ["analyze"], ["info"]],
    ids=["unknown-option", "unknown-command", "missing-argument", "no-paths"],
)
def test_usage_errors_are_one_line_exit_2(argv: list[str]) -> None:
    r = run(*argv)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("tarspot: error:") and "--help" in lines[0]


def test_quiet_and_verbose_after_the_command_name(tmp_path) -> None:
    r = run("info", str(tmp_path / "nope.log"), "-v")
    assert r.returncode == 2
    assert "Traceback" in r.stderr  # -v after the command still shows the traceback
