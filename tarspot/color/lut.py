"""The compiled segmenter: every threshold set baked into one 2**24-entry lookup table.

Entry ``r | g << 8 | b << 16`` of the table holds one bit per set (bit i = set i) computed with
the float64 reference maths of :mod:`tarspot.color.spaces`, so a lookup is *exactly* the
reference mask, for all sets at once, at the cost of one gather per pixel. Tables are cached on
disk keyed by the sets' content (not their names) and in memory per process.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import sys
import tempfile
import threading
import time
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path
from typing import Final, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from tarspot.color.spaces import SPACES, convert
from tarspot.color.thresholds import MAX_SETS, ThresholdSet, resolve_sets
from tarspot.progress import ProgressFn

log = logging.getLogger(__name__)

LUT_VERSION: Final = 1
"""Bump when the reference maths or the table layout change (invalidates caches)."""
N_COLOURS: Final = 1 << 24
_CHUNK: Final = 1 << 20
_MEMO_MAX: Final = 4
_memo: OrderedDict[str, tuple[tuple[str, ...], NDArray[np.uint8]]] = OrderedDict()
_memo_lock = threading.Lock()


@runtime_checkable
class Segmenter(Protocol):
    """Anything that turns an RGB image into one boolean mask per named set.

    ``masks(image)`` takes an (H, W, 3) uint8 RGB array and returns ``{name: (H, W) bool}`` with
    one entry per name in ``names``, in that order. It must not modify ``image``.
    """

    names: tuple[str, ...]

    def masks(self, image: NDArray[np.uint8]) -> dict[str, NDArray[np.bool_]]: ...


def _check_image(image: NDArray[np.generic]) -> NDArray[np.uint8]:
    a = np.asarray(image)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"expected an (H, W, 3) uint8 RGB image, got {a.dtype} {a.shape}")
    return a


def default_cache_dir() -> Path:
    """``$TARSPOT_CACHE_DIR``, else ``$XDG_CACHE_HOME/tarspot``, else ``~/.cache/tarspot``."""
    env = os.environ.get("TARSPOT_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg) / "tarspot"
    return Path.home() / ".cache" / "tarspot"


def _package_writable() -> bool:
    """Can numba write its cache next to tarspot's modules (``__pycache__``)?"""
    here = Path(__file__).resolve().parent
    cache = here / "__pycache__"
    return os.access(cache if cache.is_dir() else here, os.W_OK)


def ensure_numba_cache_dir() -> Path | None:
    """Send numba's on-disk cache to ``<user cache>/numba`` when tarspot is installed read-only.

    numba writes compiled kernels next to the module that defines them; on a read-only install
    (system site-packages, a container image) that fails. ``NUMBA_CACHE_DIR`` is read when numba
    is first imported, so call this before importing it. A value the user set is kept, and nothing
    changes while the package folder is writable. Returns the folder set, else None.
    """
    if os.environ.get("NUMBA_CACHE_DIR") or "numba" in sys.modules or _package_writable():
        return None
    target = default_cache_dir() / "numba"
    try:
        target.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        log.info("no writable numba cache folder (%s: %s); kernels compile at each start", target, e)
        return None
    os.environ["NUMBA_CACHE_DIR"] = str(target)
    log.debug("tarspot is installed read-only: numba cache in %s", target)
    return target


def lut_key(sets: Sequence[ThresholdSet]) -> str:
    """Content key of the table for ``sets`` in this order (names do not matter)."""
    payload = json.dumps([LUT_VERSION, [s.key() for s in sets]])
    return hashlib.sha256(payload.encode()).hexdigest()[:32]


def colours(start: int, stop: int) -> NDArray[np.uint8]:
    """RGB colours of table entries ``start..stop-1`` as an (N, 3) uint8 array."""
    idx = np.arange(start, stop, dtype=np.uint32)
    out = np.empty((stop - start, 3), dtype=np.uint8)
    out[:, 0] = idx & 0xFF
    out[:, 1] = (idx >> 8) & 0xFF
    out[:, 2] = idx >> 16
    return out


def _build_chunk(
    sets: Sequence[ThresholdSet], spaces: Sequence[str], start: int, stop: int
) -> NDArray[np.uint8]:
    rgb = colours(start, stop)
    acc = np.zeros(stop - start, dtype=np.uint8)
    for space in spaces:
        values = convert(rgb, space)
        for i, s in enumerate(sets):
            if s.space == space:
                acc |= s.mask_values(values).astype(np.uint8) << i
    return acc


def build_lut(
    sets: Sequence[ThresholdSet],
    *,
    workers: int | None = None,
    progress: ProgressFn | None = None,
) -> NDArray[np.uint8]:
    """Evaluate the reference masks of ``sets`` for all 2**24 colours (a few seconds).

    Chunks of 2**20 colours are evaluated on ``workers`` threads (default: up to 2; numpy
    releases the GIL in the conversions). Every chunk is elementwise reference maths, so the
    table does not depend on the number of threads.

    Returns
    -------
    (2**24,) uint8
        Bit i of entry ``r | g << 8 | b << 16`` is set when that colour is in set i.
    """
    from concurrent.futures import ThreadPoolExecutor

    if len(sets) > MAX_SETS:
        raise ValueError(f"at most {MAX_SETS} sets per table, got {len(sets)}")
    lut = np.zeros(N_COLOURS, dtype=np.uint8)
    spaces = [s for s in SPACES if any(t.space == s for t in sets)]
    n = workers if workers is not None else min(2, os.cpu_count() or 1)
    t0 = time.perf_counter()
    starts = list(range(0, N_COLOURS, _CHUNK))
    done = 0
    with ThreadPoolExecutor(max_workers=max(1, n)) as pool:
        futures = [(st, pool.submit(_build_chunk, sets, spaces, st, st + _CHUNK)) for st in starts]
        for st, fut in futures:
            lut[st : st + _CHUNK] = fut.result()
            done += 1
            if progress is not None:
                progress(done, len(starts), "Mi colours")
    log.info("built colour LUT for %d set(s) in %.1f s", len(sets), time.perf_counter() - t0)
    return lut


def _cache_file(cache_dir: Path, key: str) -> Path:
    return cache_dir / f"lut-v{LUT_VERSION}-{key}.npz"


def _load_cached(path: Path, key: str) -> NDArray[np.uint8] | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key:
                return None
            lut = z["lut"]
    except FileNotFoundError:
        return None
    except (OSError, ValueError, KeyError, EOFError) as e:
        log.warning("ignoring unreadable LUT cache %s (%s); rebuilding", path, e)
        return None
    if lut.dtype != np.uint8 or lut.shape != (N_COLOURS,):
        log.warning("ignoring LUT cache %s with shape %s; rebuilding", path, lut.shape)
        return None
    return lut


def _store_cached(path: Path, key: str, lut: NDArray[np.uint8]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    except OSError as e:
        log.info("LUT cache dir %s is not writable (%s); table kept in memory only", path.parent, e)
        return
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, lut=lut, key=np.array(key))
        os.replace(tmp, path)
    except OSError as e:
        log.info("could not write LUT cache %s (%s)", path, e)
        with contextlib.suppress(OSError):
            os.unlink(tmp)


def get_lut(
    sets: Sequence[ThresholdSet],
    *,
    cache_dir: str | os.PathLike[str] | None = None,
    use_cache: bool = True,
    progress: ProgressFn | None = None,
    workers: int | None = None,
) -> NDArray[np.uint8]:
    """The table for ``sets``: from memory, else the disk cache, else built (and cached).

    ``workers`` bounds the threads of a build (:func:`build_lut`); loading uses one thread.
    """
    key = lut_key(sets)
    set_keys = tuple(s.key() for s in sets)
    with _memo_lock:
        hit = _memo.get(key)
        if hit is not None:
            _memo.move_to_end(key)
            return hit[1]
        # A table already in memory that holds all these sets (e.g. lab out of the paper's
        # four): re-pack its bits instead of rebuilding.
        for keys, table in reversed(_memo.values()):
            if all(k in keys for k in set_keys):
                lut = np.zeros(N_COLOURS, dtype=np.uint8)
                for i, k in enumerate(set_keys):
                    j = keys.index(k)
                    lut |= ((table >> np.uint8(j)) & np.uint8(1)) << np.uint8(i)
                break
        else:
            lut = None
    if lut is None:
        path = _cache_file(Path(cache_dir) if cache_dir is not None else default_cache_dir(), key)
        lut = _load_cached(path, key) if use_cache else None
        if lut is None:
            lut = build_lut(sets, progress=progress, workers=workers)
            if use_cache:
                _store_cached(path, key, lut)
    lut.setflags(write=False)
    with _memo_lock:
        _memo[key] = (set_keys, lut)
        while len(_memo) > _MEMO_MAX:
            _memo.popitem(last=False)
    return lut


def clear_memory_cache() -> None:
    """Forget tables held in memory (the disk cache is untouched)."""
    with _memo_lock:
        _memo.clear()


# --- lookup kernels ----------------------------------------------------------------------------


def _lookup_numpy(image: NDArray[np.uint8], lut: NDArray[np.uint8]) -> NDArray[np.uint8]:
    import cv2

    # As little-endian uint32 an RGBA pixel is R | G<<8 | B<<16 | A<<24: mask A off -> the key.
    rgba = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2RGBA)
    key = rgba.view(np.uint32)[..., 0]
    np.bitwise_and(key, 0xFFFFFF, out=key)
    return np.take(lut, key)


_numba_kernel = None
_numba_split = None
_numba_failed = False


def _get_numba_kernel():  # type: ignore[no-untyped-def]
    global _numba_kernel, _numba_failed
    if _numba_kernel is not None or _numba_failed:
        return _numba_kernel
    try:
        ensure_numba_cache_dir()
        from numba import njit, prange

        def kernel(img, lut, out):  # type: ignore[no-untyped-def]
            h, w = out.shape
            for i in prange(h):
                for j in range(w):
                    k = (
                        np.int64(img[i, j, 0])
                        | (np.int64(img[i, j, 1]) << 8)
                        | (np.int64(img[i, j, 2]) << 16)
                    )
                    out[i, j] = lut[k]

        def split_kernel(img, lut, out):  # type: ignore[no-untyped-def]
            n, h, w = out.shape
            for i in prange(h):
                for j in range(w):
                    k = (
                        np.int64(img[i, j, 0])
                        | (np.int64(img[i, j, 1]) << 8)
                        | (np.int64(img[i, j, 2]) << 16)
                    )
                    v = lut[k]
                    for b in range(n):
                        out[b, i, j] = (v >> b) & 1

        global _numba_split
        try:
            _numba_kernel = njit(parallel=True, nogil=True, cache=True)(kernel)
            _numba_split = njit(parallel=True, nogil=True, cache=True)(split_kernel)
        except Exception:  # no writable cache location: compile without caching
            _numba_kernel = njit(parallel=True, nogil=True)(kernel)
            _numba_split = njit(parallel=True, nogil=True)(split_kernel)
    except Exception as e:  # numba missing or broken: numpy path
        log.info("numba unavailable (%s); using the numpy LUT lookup", e)
        _numba_failed = True
    return _numba_kernel


def lookup(
    image: NDArray[np.uint8], lut: NDArray[np.uint8], *, kernel: str = "auto"
) -> NDArray[np.uint8]:
    """``lut[r | g << 8 | b << 16]`` for every pixel of an (H, W, 3) uint8 RGB image.

    ``kernel``: ``"numba"`` (parallel gather, ~3x faster per frame but numba's import and cache
    load cost ~0.4 s once per process), ``"numpy"`` (never imports numba), ``"auto"`` = numba when
    available. Both give the same table entries.
    """
    global _numba_failed
    img = _check_image(image)
    if kernel not in ("auto", "numba", "numpy"):
        raise ValueError(f"kernel must be auto, numba or numpy, got {kernel!r}")
    kern = None if kernel == "numpy" else _get_numba_kernel()
    if kern is not None:
        out = np.empty(img.shape[:2], dtype=np.uint8)
        try:
            kern(img, lut, out)
            return out
        except Exception as e:  # pragma: no cover - numba compile problems on odd platforms
            log.warning("numba LUT kernel failed (%s); falling back to numpy", e)
            _numba_failed = True
    return _lookup_numpy(img, lut)


def lookup_masks(
    image: NDArray[np.uint8], lut: NDArray[np.uint8], n: int, *, kernel: str = "auto"
) -> NDArray[np.bool_]:
    """Bits 0..n-1 of ``lut[key]`` per pixel as an (n, H, W) bool array, in one pass."""
    global _numba_failed
    img = _check_image(image)
    if kernel != "numpy" and _get_numba_kernel() is not None and _numba_split is not None:
        out = np.empty((n, *img.shape[:2]), dtype=np.bool_)
        try:
            _numba_split(img, lut, out.view(np.uint8))
            return out
        except Exception as e:  # pragma: no cover
            log.warning("numba LUT kernel failed (%s); falling back to numpy", e)
            _numba_failed = True
    bits = _lookup_numpy(img, lut)
    return np.stack([(bits & np.uint8(1 << i)) != 0 for i in range(n)])


class LutSegmenter:
    """Exact, fast segmenter for up to 8 threshold sets via one 2**24-entry table.

    Parameters
    ----------
    sets
        Threshold sets, or anything :func:`~tarspot.color.thresholds.resolve_sets` accepts
        (``None`` = the paper's four).
    cache_dir
        Directory for the on-disk table cache (default :func:`default_cache_dir`). An unwritable
        directory only costs a rebuild next time.
    use_cache
        ``False`` builds in memory without reading or writing the disk cache.
    progress
        Reports the table build (only when it is not cached).
    workers
        Threads for building the table when it is not cached (default: up to 2).
    kernel
        Gather used by :meth:`bits` and :meth:`masks` (see :func:`lookup`): ``"numpy"`` for a few frames per
        process (no numba import), ``"auto"``/``"numba"`` for many.
    """

    def __init__(
        self,
        sets: Sequence[ThresholdSet] | ThresholdSet | str | os.PathLike[str] | None = None,
        *,
        cache_dir: str | os.PathLike[str] | None = None,
        use_cache: bool = True,
        progress: ProgressFn | None = None,
        workers: int | None = None,
        kernel: str = "auto",
    ) -> None:
        if kernel not in ("auto", "numba", "numpy"):
            raise ValueError(f"kernel must be auto, numba or numpy, got {kernel!r}")
        self.kernel = kernel
        if isinstance(sets, ThresholdSet):
            resolved: tuple[ThresholdSet, ...] = (sets,)
        elif isinstance(sets, (list, tuple)) and all(isinstance(s, ThresholdSet) for s in sets):
            resolved = resolve_sets(list(sets))
        else:
            resolved = resolve_sets(sets)  # type: ignore[arg-type]
        self.sets: tuple[ThresholdSet, ...] = resolved
        self.names: tuple[str, ...] = tuple(s.name for s in resolved)
        self.key = lut_key(resolved)
        self._cache_dir = None if cache_dir is None else os.fspath(cache_dir)
        self._use_cache = use_cache
        self.lut = get_lut(
            resolved, cache_dir=cache_dir, use_cache=use_cache, progress=progress, workers=workers
        )

    def __getstate__(self) -> dict[str, object]:
        # Ship the sets, not the 16 MiB table: a worker process loads it from its memory or disk
        # cache (or builds it once) when unpickling.
        state = dict(self.__dict__)
        del state["lut"]
        return state

    def __setstate__(self, state: dict[str, object]) -> None:
        self.__dict__.update(state)
        self.lut = get_lut(self.sets, cache_dir=self._cache_dir, use_cache=self._use_cache)

    def bits(self, image: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """(H, W) uint8 with bit i set where pixel is in set i (order of :attr:`names`)."""
        return lookup(image, self.lut, kernel=getattr(self, "kernel", "auto"))

    def masks(self, image: NDArray[np.uint8]) -> dict[str, NDArray[np.bool_]]:
        """``{name: (H, W) bool}`` for every set (views into one (n, H, W) array)."""
        planes = lookup_masks(image, self.lut, len(self.names), kernel=getattr(self, "kernel", "auto"))
        return {n: planes[i] for i, n in enumerate(self.names)}

    def split(self, bits: NDArray[np.uint8]) -> dict[str, NDArray[np.bool_]]:
        """Masks from a :meth:`bits` array."""
        return {n: (bits & np.uint8(1 << i)) != 0 for i, n in enumerate(self.names)}

    def __repr__(self) -> str:
        return f"LutSegmenter({', '.join(self.names)})"


class ReferenceSegmenter:
    """The float64 reference (MATLAB maths evaluated per pixel): slow, for checks and tests."""

    def __init__(
        self, sets: Sequence[ThresholdSet] | ThresholdSet | str | os.PathLike[str] | None = None
    ) -> None:
        if isinstance(sets, ThresholdSet):
            sets = (sets,)
        self.sets = resolve_sets(list(sets) if isinstance(sets, (list, tuple)) else sets)
        self.names = tuple(s.name for s in self.sets)

    def masks(self, image: NDArray[np.uint8]) -> dict[str, NDArray[np.bool_]]:
        img = _check_image(image)
        values: dict[str, NDArray[np.generic]] = {}
        out = {}
        for s in self.sets:
            if s.space not in values:
                values[s.space] = convert(img, s.space)
            out[s.name] = s.mask_values(values[s.space])
        return out
