"""The README's promises: two quick-start commands that work, and examples that match the CLI."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from tarspot.cli.main import COMMANDS, cli

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def quick_start_commands() -> list[str]:
    section = README.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = re.search(r"```bash\n(.*?)```", section, re.S)
    assert block, "Quick start has no bash block"
    return [ln.strip() for ln in block.group(1).splitlines() if ln.strip()]


def test_quick_start_has_exactly_two_commands() -> None:
    cmds = quick_start_commands()
    assert len(cmds) == 2
    assert cmds[0] == "pip install . && tarspot analyze sample_data/flight.mp4 sample_data/flight.log"
    assert cmds[1].startswith("pip install ") and "pytest" in cmds[1]


def test_ci_runs_the_readme_test_command() -> None:
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    install, test = (part.strip() for part in quick_start_commands()[1].split("&&"))
    assert install.replace("pip install", "python -m pip install -q") in ci or install in ci
    assert test in ci


def test_quick_start_main_job_runs_on_the_bundled_sample(tmp_path) -> None:
    analyze = quick_start_commands()[0].split("&&", 1)[1].strip()
    argv = shlex.split(analyze)[1:] + ["--out", str(tmp_path / "out"), "-q"]
    r = subprocess.run(
        [sys.executable, "-m", "tarspot", *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    for name in ("report.html", "grid.geojson", "suspects.geojson", "quality.json"):
        assert (tmp_path / "out" / name).stat().st_size > 0


def _code_blocks() -> list[tuple[str, str]]:
    """(language, text) of every fenced block, in order."""
    blocks: list[tuple[str, str]] = []
    lang: str | None = None
    buf: list[str] = []
    for ln in README.splitlines():
        if ln.startswith("```"):
            if lang is None:
                lang, buf = ln[3:].strip(), []
            else:
                blocks.append((lang, "\n".join(buf)))
                lang = None
        elif lang is not None:
            buf.append(ln)
    return blocks


def _example_lines() -> list[list[str]]:
    lines: list[list[str]] = []
    for lang, block in _code_blocks():
        if lang not in ("", "bash", "sh"):
            continue
        for ln in block.replace("\\\n", " ").splitlines():
            m = re.search(r"(?:^|&& )(tarspot \S+.*)$", ln.strip())
            if m:
                argv = shlex.split(m.group(1), comments=True)
                lines.append(argv)
    return lines


EXAMPLES = _example_lines()


def test_readme_has_examples_for_every_command() -> None:
    used = {argv[1] for argv in EXAMPLES if len(argv) > 1}
    assert set(COMMANDS) <= used


@pytest.mark.parametrize("argv", EXAMPLES, ids=[" ".join(a)[:60] for a in EXAMPLES])
def test_readme_example_options_exist(argv: list[str]) -> None:
    assert argv[1] in COMMANDS, argv
    help_text = CliRunner().invoke(cli, [argv[1], "--help"]).output
    for tok in argv[2:]:
        if tok.startswith("--"):
            opt = tok.split("=", 1)[0]
            assert re.search(re.escape(opt) + r"\b", help_text), f"{opt} not in tarspot {argv[1]} --help"
