"""The self-contained offline ``report.html`` (inline CSS and SVG, thumbnails as data URIs)."""

from __future__ import annotations

from tarspot.report.html import render_report, write_report

__all__ = ["render_report", "write_report"]
