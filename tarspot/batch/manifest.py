"""The batch manifest: which flights to analyze (CSV or TOML), with per-flight options.

A manifest lists one flight per CSV row or TOML ``[[flight]]`` table:

``video``
    One video path, or several chapter files (CSV: separated by ``;``; TOML: a list). GoPro
    chapters of one recording are joined in the order given.
``log``
    The flight log (ULog, DataFlash .bin/.log, MCAP, CSV).
``field``
    Field name; flights of one field are merged into a field map. Default ``"default"``.
``date``
    Survey date ``YYYY-MM-DD`` (the season table has one row per field and date). Default: the
    UTC date of the flight as analyze reports it, else ``"undated"``.
``id``
    Flight id, the name of the flight's output folder. Default: derived from field, date and the
    video's file name. Must be unique.

Every other column / key is an :class:`tarspot.pipeline.AnalyzeOptions` field (``camera``,
``space``, ``thresholds``, ``time_offset_s``, ``every_s``, ...). Names are matched leniently:
``time-offset``, ``time_offset`` and ``time_offset_s`` are the same option. A TOML manifest may
give options for every flight in a ``[defaults]`` table. Relative paths are relative to the
manifest's folder. Empty CSV cells mean "use the default".

Errors name the file and line (CSV) or table (TOML).
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as _dt
import hashlib
import io
import json
import os
import re
import tomllib
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tarspot.errors import FormatError, InputError

#: Keys describing the flight itself (everything else is an analyze option).
FLIGHT_KEYS = ("id", "video", "log", "field", "date")
_KEY_ALIASES = {
    "videos": "video",
    "video_path": "video",
    "chapters": "video",
    "mp4": "video",
    "log_path": "log",
    "flight_log": "log",
    "field_name": "field",
    "survey_date": "date",
    "flight_id": "id",
    "name": "id",
}
#: Options that are not per-flight (the batch decides them).
RESERVED_OPTIONS = ("out_dir", "overwrite", "time_range_s", "resume", "workers", "threads",
                    "keep_checkpoint")
_UNIT_SUFFIXES = ("_s", "_m", "_frac", "_px", "_deg", "_hz", "_m_s", "_rad")
_SAFE_ID = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass(frozen=True)
class FlightSpec:
    """One flight of a manifest, with paths resolved and options typed.

    Attributes
    ----------
    flight_id : str
        Unique, filesystem-safe name of the flight (its output folder under ``flights/``).
    videos : tuple of Path
        Absolute video path(s); more than one means GoPro chapters, joined in order.
    log : Path
        Absolute flight-log path.
    field : str
        Field name (flights of a field are merged).
    date : str or None
        ``YYYY-MM-DD`` survey date, or None to take it from the flight.
    options : tuple of (name, value)
        Overrides of :class:`tarspot.pipeline.AnalyzeOptions` fields, sorted by name.
    source : str
        Where the flight was declared (``"manifest.csv line 3"``), for messages.
    """

    flight_id: str
    videos: tuple[Path, ...]
    log: Path
    field: str = "default"
    date: str | None = None
    options: tuple[tuple[str, Any], ...] = ()
    source: str = ""

    @property
    def video(self) -> Path | tuple[Path, ...]:
        """The video argument for analyze: one path, or the chapter paths."""
        return self.videos[0] if len(self.videos) == 1 else self.videos

    def option_dict(self) -> dict[str, Any]:
        return dict(self.options)

    def missing_inputs(self) -> list[str]:
        """Human-readable list of input files that do not exist (empty when all are there)."""
        out = [f"video {p}: no such file" for p in self.videos if not p.is_file()]
        if not self.log.is_file():
            out.append(f"log {self.log}: no such file")
        return out

    def fingerprint(self) -> str:
        """A hash of everything that determines this flight's outputs.

        Input files enter by absolute path, size and modification time (hashing hours of video
        would cost as much as analyzing it); options by value; the tarspot version too, so an
        upgrade recomputes.
        """
        from tarspot import __version__

        def stat(p: Path) -> list[Any]:
            try:
                st = p.stat()
                return [str(p), st.st_size, st.st_mtime_ns]
            except OSError:
                return [str(p), None, None]

        videos = list(self.videos)
        if len(videos) == 1:
            # analyze joins the GoPro chapters beside a first chapter: they are inputs too
            try:
                from tarspot.video.reader import find_chapters

                videos = find_chapters(videos[0])
            except Exception:  # video package unusable here: the one path still counts
                pass
        doc = {
            "videos": [stat(p) for p in videos],
            "log": stat(self.log),
            "options": [[k, _canonical(v)] for k, v in self.options],
            "version": __version__,
        }
        blob = json.dumps(doc, sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()


@dataclass(frozen=True)
class Manifest:
    """The flights of a manifest file, in file order."""

    path: Path
    flights: tuple[FlightSpec, ...]

    def fields(self) -> dict[str, list[FlightSpec]]:
        """Flights grouped by field name (file order kept)."""
        out: dict[str, list[FlightSpec]] = {}
        for f in self.flights:
            out.setdefault(f.field, []).append(f)
        return out

    def __len__(self) -> int:
        return len(self.flights)


def _canonical(v: Any) -> Any:
    if isinstance(v, Path):
        return str(v)
    if isinstance(v, (tuple, list)):
        return [_canonical(x) for x in v]
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {k: _canonical(x) for k, x in dataclasses.asdict(v).items()}
    return v


# ---------------------------------------------------------------------------- option typing
def _default_options_cls() -> type:
    from tarspot.pipeline import AnalyzeOptions

    return AnalyzeOptions


def option_fields(options_cls: type) -> dict[str, Any]:
    """``{field name: type hint}`` of an options dataclass (per-flight fields only)."""
    try:
        hints = typing.get_type_hints(options_cls)
    except Exception:  # unresolvable annotations: fall back to the raw strings
        hints = {f.name: f.type for f in dataclasses.fields(options_cls)}
    return {
        f.name: hints.get(f.name, Any)
        for f in dataclasses.fields(options_cls)
        if f.name not in RESERVED_OPTIONS and f.init
    }


def _norm_key(key: str) -> str:
    return key.strip().lower().replace("-", "_").replace(" ", "_")


def resolve_option_name(key: str, names: Iterable[str]) -> str | None:
    """The options field a manifest key means (``time-offset`` -> ``time_offset_s``), or None."""
    k = _norm_key(key)
    names = list(names)
    if k in names:
        return k
    for suffix in _UNIT_SUFFIXES:
        if k + suffix in names:
            return k + suffix
    return None


def _strip_optional(hint: Any) -> tuple[Any, bool]:
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        nullable = len(args) < len(typing.get_args(hint))
        if len(args) == 1:
            return args[0], nullable
        return typing.Union[tuple(args)], nullable  # noqa: UP007
    return hint, False


_TRUE = {"1", "true", "yes", "y", "on"}
_FALSE = {"0", "false", "no", "n", "off"}


def coerce_option(value: Any, hint: Any, *, base_dir: Path, where: str) -> Any:
    """Convert a manifest value (a CSV string or a TOML value) to an options field's type.

    Paths are resolved relative to ``base_dir`` when the field is a ``Path`` (for ``str`` fields
    that name either a preset or a file, e.g. ``camera``, an existing relative file is resolved
    too). Raises :class:`InputError` naming ``where`` on a bad value.
    """
    hint, nullable = _strip_optional(hint)
    if isinstance(value, str) and value.strip().lower() in ("none", "null") and nullable:
        return None
    origin = typing.get_origin(hint)
    try:
        if hint is bool:
            if isinstance(value, bool):
                return value
            s = str(value).strip().lower()
            if s in _TRUE:
                return True
            if s in _FALSE:
                return False
            raise ValueError(f"expected true/false, got {value!r}")
        if hint is int:
            if isinstance(value, bool):
                raise ValueError(f"expected an integer, got {value!r}")
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(f"expected an integer, got {value!r}")
            return int(value)
        if hint is float:
            if isinstance(value, bool):
                raise ValueError(f"expected a number, got {value!r}")
            return float(value)
        if hint is Path or (isinstance(hint, type) and issubclass(hint, os.PathLike)):
            p = Path(str(value)).expanduser()
            return p if p.is_absolute() else (base_dir / p).resolve()
        if hint is str:
            s = str(value)
            if isinstance(value, str) and ("/" in s or "\\" in s or "." in s):
                cand = Path(s).expanduser()
                cand = cand if cand.is_absolute() else base_dir / cand
                if cand.exists():
                    return str(cand.resolve())
            return s
        if origin in (tuple, list, Sequence, typing.Sequence):
            args = typing.get_args(hint)
            items: list[Any]
            if isinstance(value, str):
                items = [x.strip() for x in re.split(r"[;,]", value) if x.strip()]
            elif isinstance(value, (list, tuple)):
                items = list(value)
            else:
                items = [value]
            if args and args[-1] is not Ellipsis and len(args) == len(items):
                conv = [
                    coerce_option(x, a, base_dir=base_dir, where=where) for x, a in zip(items, args)
                ]
            else:
                elem = args[0] if args else Any
                conv = [coerce_option(x, elem, base_dir=base_dir, where=where) for x in items]
            return tuple(conv) if origin is not list else conv
        if typing.get_origin(hint) is typing.Literal:
            allowed = typing.get_args(hint)
            s = str(value).strip()
            if s not in [str(a) for a in allowed]:
                raise ValueError(f"expected one of {', '.join(map(str, allowed))}, got {value!r}")
            return next(a for a in allowed if str(a) == s)
        if origin in (typing.Union, types.UnionType):
            for a in typing.get_args(hint):
                try:
                    return coerce_option(value, a, base_dir=base_dir, where=where)
                except InputError:
                    continue
            raise ValueError(f"{value!r} fits none of {hint}")
    except (TypeError, ValueError) as e:
        raise InputError(f"{where}: {e}") from None
    # Any, dict or an unknown type: pass the value as given (AnalyzeOptions validates it).
    return value


# ---------------------------------------------------------------------------- parsing
def read_manifest(
    path: str | os.PathLike[str],
    *,
    defaults: Mapping[str, Any] | None = None,
    options_cls: type | None = None,
) -> Manifest:
    """Read a CSV or TOML manifest (chosen by extension; ``.toml`` or anything else = CSV).

    Parameters
    ----------
    path : path
        The manifest file.
    defaults : mapping, optional
        Option values for every flight (e.g. from ``tarspot batch --option k=v``), overridden by
        the manifest's ``[defaults]`` table and then by per-flight values.
    options_cls : type, optional
        The options dataclass whose fields are the allowed option keys; default
        :class:`tarspot.pipeline.AnalyzeOptions`.

    Raises
    ------
    InputError
        Unreadable file, missing ``video``/``log``, unknown key, bad value, duplicate id; the
        message names the file and row/table.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such manifest file")
    cls = options_cls or _default_options_cls()
    names = option_fields(cls)
    base = p.resolve().parent
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise FormatError(f"{p}: manifest is not UTF-8 text ({e.reason})") from None
    if not text.strip():
        raise InputError(f"{p}: manifest is empty")
    entries: list[tuple[str, dict[str, Any]]]
    file_defaults: dict[str, Any] = {}
    if p.suffix.lower() == ".toml":
        entries, file_defaults = _toml_entries(p, text)
    else:
        entries = _csv_entries(p, text)
    if not entries:
        raise InputError(f"{p}: manifest lists no flights")
    cli_defaults = _typed_options(defaults or {}, names, base=Path.cwd(), where="--option")
    toml_defaults = _typed_options(file_defaults, names, base=base, where=f"{p.name} [defaults]")
    flights: list[FlightSpec] = []
    seen: dict[str, str] = {}
    for where, raw in entries:
        spec = _flight_from_entry(raw, names, base=base, where=where,
                                  defaults={**cli_defaults, **toml_defaults})
        if spec.flight_id in seen:
            raise InputError(
                f"{where}: flight id {spec.flight_id!r} is already used by {seen[spec.flight_id]}"
                " (give each flight a unique 'id')"
            )
        seen[spec.flight_id] = where
        flights.append(spec)
    return Manifest(path=p.resolve(), flights=tuple(flights))


def _csv_entries(p: Path, text: str) -> list[tuple[str, dict[str, Any]]]:
    # Comment lines (``# ...``) and blank lines are allowed; row numbers count physical rows.
    reader = csv.reader(io.StringIO(text))
    out: list[tuple[str, dict[str, Any]]] = []
    header: list[str] | None = None
    for row in reader:
        lineno = reader.line_num
        if not row or all(not c.strip() for c in row):
            continue
        if row[0].lstrip().startswith("#"):
            continue
        if header is None:
            header = [c.strip() for c in row]
            if len(set(map(_norm_key, header))) != len(header):
                raise FormatError(f"{p} line {lineno}: duplicate column names in header {header}")
            continue
        where = f"{p.name} line {lineno}"
        if len(row) > len(header):
            extra = [c for c in row[len(header):] if c.strip()]
            if extra:
                raise FormatError(
                    f"{where}: {len(row)} cells but the header has {len(header)} columns"
                )
        cells = {h: (row[i].strip() if i < len(row) else "") for i, h in enumerate(header)}
        out.append((where, {k: v for k, v in cells.items() if v != ""}))
    if header is None:
        raise InputError(f"{p}: manifest has no header row (expected e.g. 'video,log,field,date')")
    return out


def _toml_entries(p: Path, text: str) -> tuple[list[tuple[str, dict[str, Any]]], dict[str, Any]]:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise FormatError(f"{p}: not valid TOML ({e})") from None
    unknown = set(doc) - {"flight", "flights", "defaults"}
    if unknown:
        raise InputError(
            f"{p}: unknown top-level key(s) {', '.join(sorted(unknown))} "
            "(expected [defaults] and [[flight]] tables)"
        )
    flights = doc.get("flight", doc.get("flights", []))
    if not isinstance(flights, list) or not all(isinstance(f, dict) for f in flights):
        raise FormatError(f"{p}: 'flight' must be an array of tables ([[flight]])")
    defaults = doc.get("defaults", {})
    if not isinstance(defaults, dict):
        raise FormatError(f"{p}: 'defaults' must be a table ([defaults])")
    bad = [k for k in defaults if _KEY_ALIASES.get(_norm_key(k), _norm_key(k)) in FLIGHT_KEYS
           and _KEY_ALIASES.get(_norm_key(k), _norm_key(k)) != "field"]
    if bad:
        raise InputError(f"{p} [defaults]: {', '.join(bad)} must be given per flight")
    return [(f"{p.name} [[flight]] #{i + 1}", dict(f)) for i, f in enumerate(flights)], defaults


def _typed_options(
    raw: Mapping[str, Any], names: Mapping[str, Any], *, base: Path, where: str
) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in raw.items():
        norm = _KEY_ALIASES.get(_norm_key(key), _norm_key(key))
        if norm == "field":
            out["__field__"] = str(value)
            continue
        name = resolve_option_name(key, names)
        if name is None:
            raise InputError(f"{where}: unknown option {key!r}; {_known(names)}")
        out[name] = coerce_option(value, names[name], base_dir=base, where=f"{where}: {key}")
    return out


def _known(names: Mapping[str, Any]) -> str:
    return "flight keys: " + ", ".join(FLIGHT_KEYS) + "; options: " + ", ".join(sorted(names))


def _paths(value: Any, *, base: Path, where: str, key: str) -> tuple[Path, ...]:
    if isinstance(value, str):
        parts = [v.strip() for v in value.split(";") if v.strip()]
    elif isinstance(value, (list, tuple)):
        parts = [str(v).strip() for v in value if str(v).strip()]
    else:
        raise InputError(f"{where}: {key} must be a path or a list of paths, got {value!r}")
    if not parts:
        raise InputError(f"{where}: {key} is empty")
    out = []
    for s in parts:
        q = Path(s).expanduser()
        out.append(q if q.is_absolute() else (base / q))
    return tuple(Path(os.path.abspath(q)) for q in out)


def _parse_date(value: Any, where: str) -> str:
    if isinstance(value, _dt.datetime):
        return value.date().isoformat()
    if isinstance(value, _dt.date):
        return value.isoformat()
    s = str(value).strip()
    try:
        return _dt.date.fromisoformat(s[:10]).isoformat() if len(s) >= 10 else _bad_date(s, where)
    except ValueError:
        return _bad_date(s, where)


def _bad_date(s: str, where: str) -> str:
    raise InputError(f"{where}: date {s!r} is not YYYY-MM-DD")


def safe_id(text: str) -> str:
    """``text`` reduced to a filesystem- and URL-safe folder name."""
    s = _SAFE_ID.sub("-", text.strip()).strip("-.")
    return s[:120] or "flight"


def _flight_from_entry(
    raw: Mapping[str, Any],
    names: Mapping[str, Any],
    *,
    base: Path,
    where: str,
    defaults: Mapping[str, Any],
) -> FlightSpec:
    flight: dict[str, Any] = {}
    opts: dict[str, Any] = {k: v for k, v in defaults.items() if k != "__field__"}
    for key, value in raw.items():
        norm = _KEY_ALIASES.get(_norm_key(key), _norm_key(key))
        if norm in FLIGHT_KEYS:
            flight[norm] = value
            continue
        name = resolve_option_name(key, names)
        if name is None:
            if _norm_key(key) in RESERVED_OPTIONS:
                raise InputError(f"{where}: {key!r} is set by tarspot batch, not per flight")
            raise InputError(f"{where}: unknown column/key {key!r}; {_known(names)}")
        opts[name] = coerce_option(value, names[name], base_dir=base, where=f"{where}: {key}")
    for required in ("video", "log"):
        if required not in flight:
            raise InputError(f"{where}: missing '{required}'")
    videos = _paths(flight["video"], base=base, where=where, key="video")
    (log,) = _paths(flight["log"], base=base, where=where, key="log")[:1]
    field = str(flight.get("field", defaults.get("__field__", "default"))).strip() or "default"
    date = _parse_date(flight["date"], where) if flight.get("date") not in (None, "") else None
    if "id" in flight:
        fid = str(flight["id"]).strip()
        if not fid or safe_id(fid) != fid:
            raise InputError(
                f"{where}: id {fid!r} must be letters, digits, '.', '_' or '-' (it names a folder)"
            )
    else:
        fid = safe_id("-".join(x for x in (field, date or "", videos[0].stem) if x))
    return FlightSpec(
        flight_id=fid,
        videos=videos,
        log=log,
        field=field,
        date=date,
        options=tuple(sorted(opts.items())),
        source=where,
    )
