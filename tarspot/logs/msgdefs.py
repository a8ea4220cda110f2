"""Bundled ROS 2 ``.msg`` definitions (``tarspot/data/msgdefs``), concatenated the way rosbag2 does.

Used when an MCAP ROS 2 channel has an empty schema, and to write ROS 2 test bags.
"""

from __future__ import annotations

import re
from importlib import resources

_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 string wstring".split()
)
_SEP = "=" * 80


def _norm(name: str) -> tuple[str, str] | None:
    parts = [p for p in name.split("/") if p and p != "msg"]
    if len(parts) != 2:
        return None
    return parts[0], parts[1]


def _text(pkg: str, typ: str) -> str | None:
    ref = resources.files("tarspot").joinpath("data", "msgdefs", pkg, "msg", f"{typ}.msg")
    try:
        return ref.read_text(encoding="utf-8")
    except (FileNotFoundError, OSError):
        return None


def _deps(pkg: str, text: str) -> list[tuple[str, str]]:
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        typ = re.split(r"\s+", line)[0]
        typ = re.sub(r"\[.*\]$", "", typ)
        typ = re.sub(r"<=\d+$", "", typ)
        if typ in _PRIMITIVES or "=" in typ:
            continue
        if "/" in typ:
            n = _norm(typ)
            if n:
                out.append(n)
        else:
            out.append((pkg, typ))
    return out


def bundled_definition(name: str) -> str | None:
    """Full ``ros2msg`` schema text (with dependencies) of ``pkg/msg/Type``, or None if not bundled."""
    n = _norm(name)
    if n is None:
        return None
    main = _text(*n)
    if main is None:
        return None
    seen = {n}
    queue = _deps(n[0], main)
    parts = [main.rstrip("\n")]
    while queue:
        dep = queue.pop(0)
        if dep in seen:
            continue
        seen.add(dep)
        txt = _text(*dep)
        if txt is None:
            return None
        parts.append(f"{_SEP}\nMSG: {dep[0]}/{dep[1]}\n{txt.rstrip()}")
        queue.extend(_deps(dep[0], txt))
    return "\n".join(parts) + "\n"


def bundled_names() -> list[str]:
    """Every bundled type as ``pkg/msg/Type``."""
    root = resources.files("tarspot").joinpath("data", "msgdefs")
    out = []
    for pkg in root.iterdir():
        msg = pkg.joinpath("msg")
        if not msg.is_dir():
            continue
        for f in msg.iterdir():
            if f.name.endswith(".msg"):
                out.append(f"{pkg.name}/msg/{f.name[:-4]}")
    return sorted(out)
