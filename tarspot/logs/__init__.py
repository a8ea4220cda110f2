"""Flight logs in and out: format detection by content, readers and writers for every format.

``read_flight(path)`` turns a PX4 ULog, an ArduPilot DataFlash ``.bin`` or text ``.log``, an MCAP
file or a tarspot CSV into a :class:`tarspot.flight.Flight`; ``write_flight(flight, path)`` writes
one (format from the extension). See ``docs/logs.md`` for field mappings and damaged-file handling.
"""

from __future__ import annotations

import os
from pathlib import Path

from tarspot.errors import FormatError, InputError
from tarspot.flight import Flight
from tarspot.logs.base import NoPositionError
from tarspot.progress import ProgressFn

__all__ = [
    "FORMATS",
    "EXTENSIONS",
    "NoPositionError",
    "detect_format",
    "read_flight",
    "write_flight",
]

#: format name -> description
FORMATS: dict[str, str] = {
    "ulog": "PX4 ULog (.ulg)",
    "dataflash-bin": "ArduPilot DataFlash binary log (.bin)",
    "dataflash-text": "ArduPilot DataFlash text log (.log)",
    "mcap": "MCAP (foxglove JSON / ROS 2 CDR)",
    "csv": "tarspot flight CSV (.csv)",
}

#: file extension -> format written by :func:`write_flight`
EXTENSIONS: dict[str, str] = {
    ".ulg": "ulog",
    ".bin": "dataflash-bin",
    ".log": "dataflash-text",
    ".mcap": "mcap",
    ".csv": "csv",
}

_FORMAT_ALIASES = {
    "ulg": "ulog",
    "ulog": "ulog",
    "bin": "dataflash-bin",
    "dataflash": "dataflash-bin",
    "dataflash-bin": "dataflash-bin",
    "log": "dataflash-text",
    "text": "dataflash-text",
    "dataflash-text": "dataflash-text",
    "mcap": "mcap",
    "csv": "csv",
}

_SIGNATURES: tuple[tuple[bytes, int, str], ...] = (
    (b"\x89PNG\r\n\x1a\n", 0, "a PNG image"),
    (b"\xff\xd8\xff", 0, "a JPEG image"),
    (b"GIF8", 0, "a GIF image"),
    (b"ftyp", 4, "an MP4/MOV video (use it as the video argument)"),
    (b"PK\x03\x04", 0, "a ZIP archive"),
    (b"\x1f\x8b", 0, "a gzip file (decompress it first)"),
    (b"BZh", 0, "a bzip2 file (decompress it first)"),
    (b"\xfd7zXZ\x00", 0, "an xz file (decompress it first)"),
    (b"%PDF", 0, "a PDF document"),
    (b"RIFF", 0, "a RIFF (AVI/WAV) file"),
    (b"\x1aE\xdf\xa3", 0, "a Matroska/WebM video"),
    (b"SQLite format 3", 0, "an SQLite database (a ROS 1/2 db3 bag?)"),
    (b"#ROSBAG", 0, "a ROS 1 bag (convert it to MCAP with `mcap convert`)"),
)


def _describe_unknown(head: bytes) -> str:
    for sig, off, what in _SIGNATURES:
        if head[off : off + len(sig)] == sig:
            return what
    if head[:1] in (b"\xfe", b"\xfd"):
        return "binary data (a MAVLink telemetry .tlog? convert it to a DataFlash log)"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return "unrecognised binary data"
    first = text.strip().splitlines()[0][:60] if text.strip() else ""
    return f"text that is not a flight log (starts {first!r})"


def detect_format(path: str | os.PathLike[str]) -> str:
    """The format of a log file, from its content (not its name).

    Returns one of :data:`FORMATS`. Raises :class:`FormatError` naming what the file looks like
    when it is none of them, and :class:`InputError` when it is missing, a directory or empty.
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a flight log")
    size = p.stat().st_size
    if size == 0:
        raise FormatError(f"{p}: file is empty")
    with open(p, "rb") as fh:
        head = fh.read(8192)
    from tarspot.logs.mcaplog import MAGIC as MCAP_MAGIC
    from tarspot.logs.ulog import MAGIC as ULOG_MAGIC

    if head.startswith(ULOG_MAGIC[: min(len(head), 7)]) and len(head) >= 4:
        return "ulog"
    if head.startswith(MCAP_MAGIC[: min(len(head), 8)]) and len(head) >= 5:
        return "mcap"
    # a FMT record first, or (after leading junk) several FMT records early in the file
    if head[:3] == b"\xa3\x95\x80" or head.count(b"\xa3\x95\x80") >= 3:
        return "dataflash-bin"
    if len(head) < 3 and head == b"\xa3\x95"[: len(head)]:
        return "dataflash-bin"
    text = head.decode("utf-8", errors="ignore")
    if "FMT," in text and b"\x00" not in head[:512]:
        return "dataflash-text"
    from tarspot.logs.csvlog import looks_like_csv

    if looks_like_csv(text):
        return "csv"
    raise FormatError(f"{p}: not a flight log tarspot can read: {_describe_unknown(head)}")


def read_flight(path: str | os.PathLike[str], *, progress: ProgressFn | None = None) -> Flight:
    """Read any supported flight log into a :class:`Flight` (format detected from content).

    Parameters
    ----------
    path : path-like
        ULog, DataFlash ``.bin``/``.log``, MCAP or tarspot CSV.
    progress : callable, optional
        ``progress(done, total, unit)`` for long reads.

    Raises
    ------
    InputError
        Missing file or directory.
    FormatError
        Empty, unrecognised or damaged-beyond-use file; :class:`NoPositionError` (also a
        :class:`~tarspot.errors.MissingDataError`) when the log holds no position at all.

    Notes
    -----
    A file cut mid-message (a crash mid-flight) reads its valid prefix: ``meta.truncated`` is set,
    ``meta.bytes_read`` says how much was used and a warning is logged and stored in
    ``meta.warnings``.
    """
    p = Path(path)
    fmt = detect_format(p)
    if fmt == "ulog":
        from tarspot.logs.ulog import read_ulog

        return read_ulog(p, progress=progress)
    if fmt == "dataflash-bin":
        from tarspot.logs.dataflash import read_dataflash

        return read_dataflash(p, text=False, progress=progress)
    if fmt == "dataflash-text":
        from tarspot.logs.dataflash import read_dataflash

        return read_dataflash(p, text=True, progress=progress)
    if fmt == "mcap":
        from tarspot.logs.mcaplog import read_mcap

        return read_mcap(p, progress=progress)
    from tarspot.logs.csvlog import read_csv

    return read_csv(p, progress=progress)


def write_flight(
    flight: Flight,
    path: str | os.PathLike[str],
    *,
    format: str | None = None,
    overwrite: bool = True,
) -> Path:
    """Write ``flight`` to ``path`` atomically; the format comes from the extension unless given.

    ``.ulg`` PX4 ULog, ``.bin`` DataFlash binary, ``.log`` DataFlash text, ``.mcap`` MCAP (foxglove
    JSON), ``.csv`` tarspot CSV. ``format`` accepts those names or ``ulog``, ``dataflash-bin``,
    ``dataflash-text``. Raises :class:`~tarspot.errors.OutputExistsError` when ``path`` exists and
    ``overwrite`` is False. Returns the path written.
    """
    p = Path(path)
    if format is None:
        fmt = EXTENSIONS.get(p.suffix.lower())
        if fmt is None:
            raise InputError(
                f"{p}: cannot tell the log format from the extension {p.suffix!r}; use one of {', '.join(EXTENSIONS)}"
            )
    else:
        fmt = _FORMAT_ALIASES.get(format.lower().lstrip("."))
        if fmt is None:
            raise InputError(
                f"unknown log format {format!r}; use one of {', '.join(sorted(set(_FORMAT_ALIASES)))}"
            )
    if fmt == "ulog":
        from tarspot.logs.ulog import write_ulog

        return write_ulog(flight, p, overwrite=overwrite)
    if fmt == "dataflash-bin":
        from tarspot.logs.dataflash import write_bin

        return write_bin(flight, p, overwrite=overwrite)
    if fmt == "dataflash-text":
        from tarspot.logs.dataflash import write_text

        return write_text(flight, p, overwrite=overwrite)
    if fmt == "mcap":
        from tarspot.logs.mcaplog import write_mcap

        return write_mcap(flight, p, overwrite=overwrite)
    from tarspot.logs.csvlog import write_csv

    return write_csv(flight, p, overwrite=overwrite)
