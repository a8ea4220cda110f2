"""Atomic outputs: complete or absent, never half-written; normal permissions; no overwrite."""

from __future__ import annotations

import os

import pytest

from tarspot.atomic import atomic_open, write_text
from tarspot.errors import OutputExistsError


def test_failed_write_leaves_target_untouched(tmp_path) -> None:
    target = tmp_path / "out.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(target) as fh:
        fh.write("new, half")
        raise RuntimeError("crash mid-write")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.txt"]


def test_refuses_overwrite_when_asked(tmp_path) -> None:
    target = tmp_path / "out.txt"
    write_text(target, "a")
    with pytest.raises(OutputExistsError):
        write_text(target, "b", overwrite=False)
    assert target.read_text() == "a"


def test_permissions_follow_umask(tmp_path) -> None:
    old = os.umask(0o022)
    try:
        p = write_text(tmp_path / "x.txt", "hi")
    finally:
        os.umask(old)
    assert (p.stat().st_mode & 0o777) == 0o644
