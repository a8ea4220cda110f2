"""Shared CLI helpers: JSON/human output formatting and common options."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any, TypeVar

import click

F = TypeVar("F", bound=Callable[..., Any])


def json_option(f: F) -> F:
    """``--json``: print the result as JSON on stdout instead of a human table."""
    return click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")(f)  # type: ignore[return-value]


def overwrite_option(f: F) -> F:
    """``--overwrite``: allow replacing existing outputs."""
    return click.option("--overwrite", is_flag=True, help="Replace existing outputs.")(f)  # type: ignore[return-value]


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "item") and callable(x.item):  # numpy scalar
        try:
            return _jsonable(x.item())
        except (ValueError, TypeError):
            pass
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def dumps(obj: Any) -> str:
    """JSON text with NaN/inf as null and numpy scalars converted."""
    return json.dumps(_jsonable(obj), indent=2, ensure_ascii=False, default=str)


def echo_json(obj: Any) -> None:
    click.echo(dumps(obj))


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        if abs(v) >= 1e5:  # e.g. UTC offsets in Unix seconds: keep the digits
            return f"{v:.3f}"
        return f"{v:.6g}"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (list, tuple)):
        return ", ".join(_fmt(x) for x in v) if v else "-"
    return str(v)


def format_mapping(d: dict[str, Any], indent: int = 0) -> str:
    """Human-readable nested key/value listing."""
    lines: list[str] = []
    pad = "  " * indent
    width = max((len(str(k)) for k in d), default=0)
    for k, v in d.items():
        if isinstance(v, dict):
            if not v:
                lines.append(f"{pad}{str(k):<{width}}  -")
                continue
            lines.append(f"{pad}{k}:")
            lines.append(format_mapping(v, indent + 1))
        else:
            lines.append(f"{pad}{str(k):<{width}}  {_fmt(v)}")
    return "\n".join(lines)


def format_table(rows: list[dict[str, Any]], columns: list[str] | None = None) -> str:
    """A plain aligned text table."""
    if not rows:
        return "(none)"
    cols = columns or list(rows[0])
    cells = [[_fmt(r.get(c)) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    head = "  ".join(c.ljust(w) for c, w in zip(cols, widths))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(v.rjust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join([head, sep, *body])
