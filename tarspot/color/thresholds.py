"""Threshold sets: the TOML schema in ``thresholds/``, MATLAB ``createMask.m`` import/export, lookup.

A :class:`ThresholdSet` is a box in one colour space, in the MATLAB units of that space for a uint8
image (see :mod:`tarspot.color.spaces`), with **inclusive** bounds, exactly as the Color
Thresholder's generated code tests them (``I >= channelMin & I <= channelMax``). The TOML schema is
documented in ``thresholds/README.md``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import hashlib
import importlib.resources
import json
import logging
import math
import os
import re
import tomllib
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from tarspot.color.spaces import CHANNEL_RANGES, CHANNELS, INTEGER_SPACES, SPACES, convert
from tarspot.errors import FormatError, InputError

log = logging.getLogger(__name__)

SCHEMA_VERSION: Final = 1
MAX_SETS: Final = 8
"""A :class:`~tarspot.color.lut.LutSegmenter` stores one bit per set in a uint8."""

_NAME_RE: Final = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")


class ThresholdError(InputError):
    """A threshold file or set is malformed (the message names the file, key and problem)."""


@dataclass(frozen=True)
class ThresholdSet:
    """An inclusive box in one colour space (MATLAB units for a uint8 image).

    Attributes
    ----------
    name : str
        Identifier used for mask names, file names and CSV columns (letters, digits, ``_.+-``).
    space : {"rgb", "hsv", "ycbcr", "lab"}
    lo, hi : tuple of 3 float
        Inclusive per-channel bounds, channel order of :data:`~tarspot.color.spaces.CHANNELS`.
    hue_wrap : bool
        HSV only: the hue range runs through red, ``H >= lo[0] or H <= hi[0]`` (needs
        ``lo[0] >= hi[0]``), as the Color Thresholder generates it.
    invert : bool
        Select the complement of the box (the app's "Invert mask").
    provenance : str
        Free text: where the numbers came from.
    source : str
        Where this set was loaded from (file path, ``tarspot:thresholds/lab.toml``, or ``""``).
    """

    name: str
    space: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    hue_wrap: bool = False
    invert: bool = False
    provenance: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        where = self.source or self.name or "threshold set"
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise ThresholdError(
                f"{where}: name {self.name!r} must be 1-64 letters, digits or _.+- "
                "(it is used in file names and CSV columns)"
            )
        if self.space not in SPACES:
            raise ThresholdError(f"{where}: space {self.space!r} is not one of {', '.join(SPACES)}")
        lo = _three(self.lo, where, "lo")
        hi = _three(self.hi, where, "hi")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "hue_wrap", bool(self.hue_wrap))
        object.__setattr__(self, "invert", bool(self.invert))
        names = CHANNELS[self.space]
        for k in range(3):
            rmin, rmax = CHANNEL_RANGES[self.space][k]
            for label, v in (("min", lo[k]), ("max", hi[k])):
                if not (rmin <= v <= rmax):
                    raise ThresholdError(
                        f"{where}: {self.space} channel {names[k]} {label} = {v:g} is outside "
                        f"[{rmin:g}, {rmax:g}] (MATLAB units for a uint8 image)"
                    )
            wraps = k == 0 and self.hue_wrap
            if lo[k] > hi[k] and not wraps:
                hint = (
                    " (set hue_wrap = true for a hue range through red)"
                    if self.space == "hsv" and k == 0
                    else ""
                )
                raise ThresholdError(
                    f"{where}: {self.space} channel {names[k]} min {lo[k]:g} > max {hi[k]:g}{hint}"
                )
        if self.hue_wrap:
            if self.space != "hsv":
                raise ThresholdError(f"{where}: hue_wrap is only meaningful for space 'hsv'")
            if lo[0] < hi[0]:
                raise ThresholdError(
                    f"{where}: hue_wrap needs H min >= H max (the range runs from min up through "
                    f"1 = 0 to max), got min {lo[0]:g} < max {hi[0]:g}"
                )

    @property
    def channels(self) -> tuple[str, str, str]:
        """Channel names of the space (e.g. ``("L", "a", "b")``)."""
        return CHANNELS[self.space]

    def key(self) -> str:
        """A hex digest of what decides the mask (space, bounds, wrap, invert), not of the name."""
        payload = json.dumps(
            [
                self.space,
                [float(v).hex() for v in self.lo],
                [float(v).hex() for v in self.hi],
                self.hue_wrap,
                self.invert,
            ]
        )
        return hashlib.sha256(payload.encode()).hexdigest()

    def mask_values(self, values: NDArray[Any]) -> NDArray[np.bool_]:
        """Mask of converted colour values ``(..., 3)`` in this set's space (reference semantics)."""
        c = [values[..., k] for k in range(3)]
        m1 = (
            (c[1] >= self.lo[1])
            & (c[1] <= self.hi[1])
            & (c[2] >= self.lo[2])
            & (c[2] <= self.hi[2])
        )
        if self.hue_wrap:
            m0 = (c[0] >= self.lo[0]) | (c[0] <= self.hi[0])
        else:
            m0 = (c[0] >= self.lo[0]) & (c[0] <= self.hi[0])
        m = m0 & m1
        return ~m if self.invert else m

    def mask(self, rgb: NDArray[np.uint8]) -> NDArray[np.bool_]:
        """Reference mask of (..., 3) uint8 RGB: MATLAB conversion, then the inclusive box."""
        return self.mask_values(convert(rgb, self.space))

    def with_name(self, name: str) -> ThresholdSet:
        return dataclasses.replace(self, name=name)

    def to_dict(self) -> dict[str, Any]:
        """The TOML document of this set (see :func:`dumps_toml`)."""
        d: dict[str, Any] = {
            "tarspot_thresholds": SCHEMA_VERSION,
            "name": self.name,
            "space": self.space,
            "hue_wrap": self.hue_wrap,
            "invert": self.invert,
        }
        if self.provenance:
            d["provenance"] = self.provenance
        d["bounds"] = {
            ch: [_clean(self.lo[k]), _clean(self.hi[k])] for k, ch in enumerate(self.channels)
        }
        return d


def _clean(v: float) -> float | int:
    return int(v) if float(v).is_integer() else float(v)


def _three(v: Any, where: str, label: str) -> tuple[float, float, float]:
    try:
        t = tuple(float(x) for x in v)
    except (TypeError, ValueError):
        raise ThresholdError(f"{where}: {label} must be 3 numbers, got {v!r}") from None
    if len(t) != 3:
        raise ThresholdError(f"{where}: {label} must be 3 numbers, got {len(t)}")
    if not all(math.isfinite(x) for x in t):
        raise ThresholdError(f"{where}: {label} must be finite numbers, got {t}")
    # + 0.0 turns -0.0 into 0.0: the same box must have the same key whichever way it was written
    return (t[0] + 0.0, t[1] + 0.0, t[2] + 0.0)


# --- TOML --------------------------------------------------------------------------------------

_TOP_KEYS: Final = {
    "tarspot_thresholds",
    "name",
    "space",
    "hue_wrap",
    "invert",
    "provenance",
    "bounds",
    "notes",
}


def parse_toml(text: str, *, source: str = "<string>") -> ThresholdSet:
    """Parse and validate one threshold set from TOML text (schema: ``thresholds/README.md``)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ThresholdError(f"{source}: not valid TOML: {e}") from None
    return from_dict(doc, source=source)


def from_dict(doc: dict[str, Any], *, source: str = "<dict>") -> ThresholdSet:
    """Validate a parsed TOML document into a :class:`ThresholdSet`."""
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise ThresholdError(
            f"{source}: unknown key {unknown[0]!r} (allowed: {', '.join(sorted(_TOP_KEYS))})"
        )
    ver = doc.get("tarspot_thresholds", SCHEMA_VERSION)
    if ver != SCHEMA_VERSION:
        raise ThresholdError(
            f"{source}: key 'tarspot_thresholds' = {ver!r}; this tarspot reads version {SCHEMA_VERSION}"
        )
    for key, typ in (("name", str), ("space", str), ("provenance", str), ("notes", str)):
        if key in doc and not isinstance(doc[key], typ):
            raise ThresholdError(f"{source}: key {key!r} must be a string, got {doc[key]!r}")
    for key in ("hue_wrap", "invert"):
        if key in doc and not isinstance(doc[key], bool):
            raise ThresholdError(f"{source}: key {key!r} must be true or false, got {doc[key]!r}")
    if "space" not in doc:
        raise ThresholdError(f"{source}: missing key 'space' (one of {', '.join(SPACES)})")
    space = doc["space"].lower()
    if space not in SPACES:
        raise ThresholdError(
            f"{source}: key 'space' = {doc['space']!r} is not one of {', '.join(SPACES)}"
        )
    bounds = doc.get("bounds")
    if not isinstance(bounds, dict):
        raise ThresholdError(
            f"{source}: missing table [bounds] with keys {', '.join(CHANNELS[space])}"
        )
    chans = CHANNELS[space]
    lo: list[float] = []
    hi: list[float] = []
    got = dict(bounds)
    for ch in chans:
        if ch not in got:
            raise ThresholdError(f"{source}: missing key 'bounds.{ch}' = [min, max]")
        v = got.pop(ch)
        if (
            not isinstance(v, list)
            or len(v) != 2
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        ):
            raise ThresholdError(
                f"{source}: key 'bounds.{ch}' must be [min, max] numbers, got {v!r}"
            )
        lo.append(float(v[0]))
        hi.append(float(v[1]))
    if got:
        raise ThresholdError(
            f"{source}: unknown key 'bounds.{next(iter(got))}' for space {space!r} "
            f"(channels: {', '.join(chans)})"
        )
    name = doc.get("name") or (
        Path(source).stem if source and not source.startswith("<") else space
    )
    return ThresholdSet(
        name=name,
        space=space,
        lo=(lo[0], lo[1], lo[2]),
        hi=(hi[0], hi[1], hi[2]),
        hue_wrap=doc.get("hue_wrap", False),
        invert=doc.get("invert", False),
        provenance=doc.get("provenance", ""),
        source=source,
    )


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # JSON string escapes are valid TOML
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dumps_toml(ts: ThresholdSet) -> str:
    """TOML text of a set (schema ``thresholds/README.md``); :func:`parse_toml` reads it back."""
    d = ts.to_dict()
    lines = [
        "# tarspot threshold set (schema: thresholds/README.md). Inclusive bounds in MATLAB units",
        f"# for a uint8 image; channels of {ts.space}: {', '.join(ts.channels)}.",
    ]
    for k, v in d.items():
        if k != "bounds":
            lines.append(f"{k} = {_toml_value(v)}")
    lines += ["", "[bounds]"]
    lines += [f"{ch} = {_toml_value(b)}" for ch, b in d["bounds"].items()]
    return "\n".join(lines) + "\n"


def save_toml(ts: ThresholdSet, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
    """Write ``ts`` as TOML to ``path`` atomically."""
    from tarspot.atomic import write_text

    return write_text(path, dumps_toml(ts), overwrite=overwrite)


# --- createMask.m import -----------------------------------------------------------------------

_NUM: Final = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_FUNC_RE: Final = re.compile(r"^[ \t]*function\b[^\n=]*=\s*(\w+)\s*\(", re.MULTILINE)
_ASSIGN_RE: Final = re.compile(rf"\b(\w+)\s*=\s*({_NUM})\s*;")
_CMP_RE: Final = re.compile(
    rf"\w+\s*\(\s*:\s*,\s*:\s*,\s*([123])\s*\)\s*(>=|<=|>|<)\s*(\w+|{_NUM})"
)
_CHANNEL_VAR_RE: Final = re.compile(rf"\bchannel([123])(Min|Max)\w*\s*=\s*({_NUM})\s*;")


def _strip_comments(text: str) -> str:
    out = []
    for line in text.splitlines():
        # MATLAB comments start at % outside strings; generated code has no strings with %.
        i = line.find("%")
        out.append(line if i < 0 else line[:i])
    return "\n".join(out)


def _split_functions(text: str) -> list[tuple[str, str]]:
    starts = list(_FUNC_RE.finditer(text))
    if not starts:
        return [("createMask", text)]
    parts = []
    for i, m in enumerate(starts):
        end = starts[i + 1].start() if i + 1 < len(starts) else len(text)
        parts.append((m.group(1), text[m.start() : end]))
    return parts


def _detect_space(code: str, where: str) -> str:
    m = re.search(r"\brgb2(hsv|ycbcr|lab)\s*\(\s*\w+\s*\)", code, re.IGNORECASE)
    if m:
        return m.group(1).lower()
    if re.search(r"applycform", code) and re.search(r"srgb2lab", code, re.IGNORECASE):
        log.warning(
            "%s: old-style export (makecform srgb2lab + applycform); tarspot applies rgb2lab, "
            "which is close to but not bit-identical with the ICC path",
            where,
        )
        return "lab"
    if re.search(r"\bI\s*=\s*\w+\s*;", code):
        return "rgb"
    # No conversion at all: the comparisons are on the function's RGB input itself.
    sig = re.search(r"\bfunction\b[^\n]*?\w+\s*\(\s*(\w+)", code)
    if sig and re.search(rf"\b{re.escape(sig.group(1))}\s*\(\s*:\s*,\s*:\s*,\s*[123]\s*\)", code):
        return "rgb"
    raise FormatError(
        f"{where}: cannot tell the colour space (no 'I = rgb2hsv(...)', rgb2ycbcr, rgb2lab, "
        "applycform or 'I = RGB;' line)"
    )


def _parse_one(
    func: str, body: str, where: str
) -> tuple[str, list[float], list[float], bool, bool]:
    if re.search(r"\bpolyBW\b|\bapplyPolygons\b|\brotateColorSpace\b", body):
        raise FormatError(
            f"{where}: function {func} uses point-cloud polygon selections (polyBW/applyPolygons); "
            "tarspot imports slider thresholds only - in the Color Thresholder clear the polygons "
            "and export again"
        )
    code = _strip_comments(body)
    space = _detect_space(code, where)
    values: dict[str, float] = {}
    for m in _ASSIGN_RE.finditer(code):
        values[m.group(1)] = float(m.group(2))  # later assignments win, as in MATLAB
    lo: list[float | None] = [None, None, None]
    hi: list[float | None] = [None, None, None]
    strict_lo = [False] * 3
    strict_hi = [False] * 3
    # Mask expression: sliderBW = ... or (older exports) BW = ...; find comparisons on I(:,:,k).
    for m in _CMP_RE.finditer(code):
        k = int(m.group(1)) - 1
        op, rhs = m.group(2), m.group(3)
        if re.fullmatch(_NUM, rhs):
            val: float | None = float(rhs)
        else:
            val = values.get(rhs)
            if val is None:
                raise FormatError(
                    f"{where}: function {func} compares channel {k + 1} with {rhs!r}, "
                    "which is never assigned a number"
                )
        if op.startswith(">"):
            lo[k], strict_lo[k] = val, op == ">"
        else:
            hi[k], strict_hi[k] = val, op == "<"
    if all(v is None for v in lo + hi):
        # No mask expression found: fall back to the generator's variable names.
        for m in _CHANNEL_VAR_RE.finditer(code):
            k = int(m.group(1)) - 1
            (lo if m.group(2) == "Min" else hi)[k] = float(m.group(3))
    names = CHANNELS[space]
    for k in range(3):
        for label, arr in (("Min", lo), ("Max", hi)):
            if arr[k] is None:
                raise FormatError(
                    f"{where}: function {func} has no number for channel{k + 1}{label} "
                    f"({space} {names[k]}); all six thresholds are needed"
                )
    lo_f = [float(v) for v in lo if v is not None]
    hi_f = [float(v) for v in hi if v is not None]
    for k in range(3):
        if strict_lo[k]:
            lo_f[k] = (
                math.floor(lo_f[k]) + 1.0
                if space in INTEGER_SPACES
                else math.nextafter(lo_f[k], math.inf)
            )
        if strict_hi[k]:
            hi_f[k] = (
                math.ceil(hi_f[k]) - 1.0
                if space in INTEGER_SPACES
                else math.nextafter(hi_f[k], -math.inf)
            )
    # Hue wrap-around: channel-1 clause joined with '|'.
    wrap = bool(
        re.search(r"\(\s*\w+\s*\(\s*:\s*,\s*:\s*,\s*1\s*\)\s*>=?\s*[\w.+-]+\s*\)\s*\|", code)
        or re.search(r"\|\s*\(?\s*\w+\s*\(\s*:\s*,\s*:\s*,\s*1\s*\)\s*<", code)
    )
    if wrap and space != "hsv":
        raise FormatError(
            f"{where}: function {func} ORs channel 1 but the space is {space}, not hsv"
        )
    if space == "hsv" and not wrap and lo_f[0] > hi_f[0]:
        raise FormatError(
            f"{where}: function {func} has channel1Min {lo_f[0]:g} > channel1Max {hi_f[0]:g} without "
            "the hue wrap-around form ('|'); MATLAB would select nothing"
        )
    invert = bool(re.search(r"\bBW\s*=\s*~\s*(?:BW|sliderBW)\b", code))
    # Exports made from a double image carry RGB/YCbCr thresholds on a 0..1 scale; the
    # generator marks them with its float-input preamble (isnan/mat2gray lines).
    float_input = bool(re.search(r"\bmat2gray\s*\(|\bisnan\s*\(", code))
    small = max(lo_f + hi_f) <= 1.0
    if space in INTEGER_SPACES and small and float_input:
        log.warning(
            "%s: thresholds of function %s are on a 0..1 scale (exported from a double image); "
            "scaling them to 0..255 for uint8 images",
            where,
            func,
        )
        lo_f = [v * 255.0 for v in lo_f]
        hi_f = [v * 255.0 for v in hi_f]
        if space == "ycbcr":
            log.warning(
                "%s: for double images MATLAB does not round YCbCr; masks may differ from MATLAB "
                "by up to half a level at the bounds",
                where,
            )
    elif space in INTEGER_SPACES and small and any(not v.is_integer() for v in lo_f + hi_f):
        log.warning(
            "%s: function %s has %s thresholds all <= 1 but no double-image preamble; using them "
            "as 0..255 values (multiply by 255 if the export came from a double image)",
            where,
            func,
            space,
        )
    return space, lo_f, hi_f, wrap, invert


def parse_createmask(text: str, *, source: str = "<createMask.m>") -> tuple[ThresholdSet, ...]:
    """Parse every mask function of a Color Thresholder ``createMask.m`` export.

    Handles the current generator (``sliderBW``), older exports (``BW = (I(:,:,1) >= ...``),
    the HSV hue wrap-around form, the ``BW = ~BW;`` invert line, exports from double images
    (0..1 RGB/YCbCr thresholds), and common hand edits (renamed input, suffixed variable names,
    trailing comments, strict ``>``/``<`` comparisons, several functions per file). Point-cloud
    polygon exports are rejected with a clear message.
    """
    if "channel" not in text and "(:,:," not in re.sub(r"\s", "", text):
        raise FormatError(f"{source}: does not look like a Color Thresholder createMask.m export")
    stem = Path(source).stem if not source.startswith("<") else "createMask"
    out: list[ThresholdSet] = []
    used: set[str] = set()
    for func, body in _split_functions(text):
        if not _CMP_RE.search(_strip_comments(body)) and not _CHANNEL_VAR_RE.search(body):
            continue  # a helper function without thresholds
        space, lo, hi, wrap, invert = _parse_one(func, body, source)
        if func != "createMask":
            base = func
        elif stem != "createMask" and _NAME_RE.match(stem):
            base = stem
        else:
            base = space
        name = re.sub(r"[^A-Za-z0-9_.+-]", "_", base)[:64] or space
        if name in used:
            name = f"{name}_{len(used) + 1}"
        used.add(name)
        out.append(
            ThresholdSet(
                name=name,
                space=space,
                lo=(lo[0], lo[1], lo[2]),
                hi=(hi[0], hi[1], hi[2]),
                hue_wrap=wrap,
                invert=invert,
                provenance=f"imported from MATLAB Color Thresholder export {Path(source).name}"
                + (f" (function {func})" if func != "createMask" else ""),
                source=source,
            )
        )
    if not out:
        raise FormatError(f"{source}: no thresholded mask function found")
    return tuple(out)


def read_createmask(path: str | os.PathLike[str]) -> tuple[ThresholdSet, ...]:
    """All threshold sets in a ``createMask.m`` file (see :func:`parse_createmask`)."""
    p = Path(path)
    text = _read_text(p)
    return parse_createmask(text, source=str(p))


# --- createMask.m export -----------------------------------------------------------------------


def _mnum(v: float) -> str:
    s = f"{v:.3f}"
    return s if float(s) == v else repr(float(v))


def to_createmask(ts: ThresholdSet, *, function: str = "createMask") -> str:
    """MATLAB code equivalent to ``ts`` in the Color Thresholder's ``createMask.m`` format.

    Bounds are printed with 3 decimals like the app, or with full precision when 3 decimals would
    change the value. Run it in MATLAB as ``[BW, masked] = createMask(RGB)`` on a uint8 RGB image.
    """
    if not re.fullmatch(r"[A-Za-z]\w{0,62}", function):
        raise ValueError(f"not a valid MATLAB function name: {function!r}")
    conv = {
        "rgb": "I = RGB;",
        "hsv": "I = rgb2hsv(RGB);",
        "ycbcr": "I = rgb2ycbcr(RGB);",
        "lab": "I = rgb2lab(RGB);",
    }[ts.space]
    date = _dt.date.today().strftime("%d-%b-%Y")
    lines = [
        f"function [BW,maskedRGBImage] = {function}(RGB)",
        f"%{function}  Threshold RGB image using thresholds exported by tarspot.",
        f"%  [BW,MASKEDRGBIMAGE] = {function}(RGB) thresholds image RGB using the",
        f"%  {ts.space} box of tarspot threshold set '{ts.name}' and returns the binary mask BW",
        "%  and a copy of RGB with pixels outside the mask set to zero.",
        "%  Same layout as the code exported by MATLAB's colorThresholder app.",
        f"%  Provenance: {ts.provenance}" if ts.provenance else "%",
        "",
        f"% Exported by tarspot on {date}",
        "",
        "",
        "% Convert RGB image to chosen color space",
        conv,
        "",
    ]
    for k in range(3):
        lines += [
            f"% Define thresholds for channel {k + 1} based on histogram settings",
            f"channel{k + 1}Min = {_mnum(ts.lo[k])};",
            f"channel{k + 1}Max = {_mnum(ts.hi[k])};",
            "",
        ]
    lines.append("% Create mask based on chosen histogram thresholds")
    if ts.hue_wrap:
        c1 = "( (I(:,:,1) >= channel1Min) | (I(:,:,1) <= channel1Max) )"
    else:
        c1 = "(I(:,:,1) >= channel1Min ) & (I(:,:,1) <= channel1Max)"
    lines += [
        f"sliderBW = {c1} & ...",
        "    (I(:,:,2) >= channel2Min ) & (I(:,:,2) <= channel2Max) & ...",
        "    (I(:,:,3) >= channel3Min ) & (I(:,:,3) <= channel3Max);",
        "BW = sliderBW;",
    ]
    if ts.invert:
        lines += ["", "% Invert mask", "BW = ~BW;"]
    lines += [
        "",
        "% Initialize output masked image based on input image.",
        "maskedRGBImage = RGB;",
        "",
        "% Set background pixels where BW is false to zero.",
        "maskedRGBImage(repmat(~BW,[1 1 3])) = 0;",
        "",
        "end",
        "",
    ]
    return "\n".join(lines)


def save_createmask(
    ts: ThresholdSet, path: str | os.PathLike[str], *, overwrite: bool = False
) -> Path:
    """Write ``ts`` as a runnable MATLAB function; the function is named after the file."""
    from tarspot.atomic import write_text

    p = Path(path)
    func = re.sub(r"\W", "_", p.stem)
    if not func or not func[0].isalpha():
        func = "createMask_" + func
    return write_text(p, to_createmask(ts, function=func), overwrite=overwrite)


# --- loading -----------------------------------------------------------------------------------


def _read_text(p: Path) -> str:
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a threshold file")
    try:
        return p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        try:
            return p.read_text(encoding="latin-1")
        except OSError as e:
            raise InputError(f"{p}: cannot read: {e.strerror}") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read: {e.strerror}") from None


def load_all(path: str | os.PathLike[str]) -> tuple[ThresholdSet, ...]:
    """Every set in a file: one from a ``.toml``, one or more from a ``createMask.m``."""
    p = Path(path)
    if p.suffix.lower() == ".m":
        return read_createmask(p)
    return (parse_toml(_read_text(p), source=str(p)),)


def load_thresholds(path: str | os.PathLike[str], *, function: str | None = None) -> ThresholdSet:
    """Load one threshold set from a TOML file or a ``createMask.m`` export.

    Parameters
    ----------
    path
        ``.toml`` (schema in ``thresholds/README.md``) or ``.m`` (MATLAB Color Thresholder export).
    function
        For a ``.m`` file holding several mask functions, the one to use (by function or set name).
    """
    sets = load_all(path)
    if function is not None:
        pick = [s for s in sets if s.name == function or f"(function {function})" in s.provenance]
        if not pick:
            raise ThresholdError(
                f"{path}: no mask function {function!r} (found: {', '.join(s.name for s in sets)})"
            )
        return pick[0]
    if len(sets) > 1:
        raise ThresholdError(
            f"{path}: holds {len(sets)} mask functions ({', '.join(s.name for s in sets)}); "
            "choose one (function=...) or use resolve_sets() for all"
        )
    return sets[0]


_PAPER_FILES: Final = ("rgb.toml", "hsv.toml", "ycbcr.toml", "lab.toml")


def _shipped_dir_text(name: str) -> tuple[str, str]:
    """Text and source label of a shipped threshold file (package data, else the repo copy)."""
    try:
        res = (
            importlib.resources.files("tarspot")
            .joinpath("data")
            .joinpath("thresholds")
            .joinpath(name)
        )
        if res.is_file():
            return res.read_text(encoding="utf-8"), f"tarspot:thresholds/{name}"
    except (ModuleNotFoundError, FileNotFoundError, NotADirectoryError, OSError):
        pass
    repo = Path(__file__).resolve().parents[2] / "thresholds" / name
    if repo.is_file():
        return repo.read_text(encoding="utf-8"), str(repo)
    raise InputError(f"shipped threshold file {name} not found (broken installation?)")


def shipped_names() -> tuple[str, ...]:
    """Names (file stems) of the threshold files shipped with tarspot."""
    names: set[str] = set()
    try:
        d = importlib.resources.files("tarspot").joinpath("data").joinpath("thresholds")
        names |= {Path(e.name).stem for e in d.iterdir() if e.name.endswith(".toml")}
    except (ModuleNotFoundError, FileNotFoundError, NotADirectoryError, OSError):
        pass
    repo = Path(__file__).resolve().parents[2] / "thresholds"
    if repo.is_dir():
        names |= {p.stem for p in repo.glob("*.toml")}
    return tuple(sorted(names))


def shipped_set(name: str) -> ThresholdSet:
    """A shipped set by file stem (``"lab"`` -> ``thresholds/lab.toml``)."""
    text, src = _shipped_dir_text(f"{name}.toml")
    return parse_toml(text, source=src)


def paper_sets() -> tuple[ThresholdSet, ...]:
    """The paper's four sets, in order rgb, hsv, ycbcr, lab (shipped in ``thresholds/``)."""
    return tuple(shipped_set(Path(f).stem) for f in _PAPER_FILES)


def resolve_sets(
    spec: None
    | str
    | os.PathLike[str]
    | ThresholdSet
    | Sequence[str | os.PathLike[str] | ThresholdSet],
) -> tuple[ThresholdSet, ...]:
    """Turn a user's threshold specification into sets.

    ``None``, ``"paper"`` or ``"all"``: the paper's four sets. A shipped name (``"lab"``) or a
    comma-separated list of them (``"rgb,lab"``). A path to a ``.toml`` or ``createMask.m`` file,
    or a directory (all ``*.toml`` and ``*.m`` in it, sorted). A :class:`ThresholdSet`. A sequence
    of any of these (concatenated). Names must be unique; at most 8 sets.
    """
    out = list(_resolve(spec))
    seen: set[str] = set()
    for s in out:
        if s.name in seen:
            raise ThresholdError(
                f"two threshold sets are named {s.name!r} ({s.source or 'given'}); names must be unique"
            )
        seen.add(s.name)
    if not out:
        raise ThresholdError(f"no threshold sets found in {spec!r}")
    if len(out) > MAX_SETS:
        raise ThresholdError(f"{len(out)} threshold sets given; at most {MAX_SETS} at once")
    return tuple(out)


def _resolve(spec: Any) -> Iterable[ThresholdSet]:
    if spec is None:
        return paper_sets()
    if isinstance(spec, ThresholdSet):
        return (spec,)
    if isinstance(spec, (str, os.PathLike)):
        s = os.fspath(spec)
        p = Path(s)
        if p.is_dir():
            files = sorted(
                f for f in p.iterdir() if f.suffix.lower() in (".toml", ".m") and f.is_file()
            )
            if not files:
                raise ThresholdError(f"{p}: directory holds no .toml or .m threshold files")
            return tuple(x for f in files for x in load_all(f))
        if p.exists() or p.suffix.lower() in (".toml", ".m") or os.sep in s:
            return load_all(p)
        if s.lower() in ("paper", "all", "default"):
            return paper_sets()
        names = [n.strip() for n in s.split(",") if n.strip()]
        known = shipped_names()
        for n in names:
            if n not in known:
                raise ThresholdError(
                    f"{n!r} is neither a file nor a shipped threshold set ({', '.join(known)})"
                )
        return tuple(shipped_set(n) for n in names)
    if isinstance(spec, Sequence):
        return tuple(x for item in spec for x in _resolve(item))
    raise TypeError(f"cannot resolve threshold sets from {type(spec).__name__}")
