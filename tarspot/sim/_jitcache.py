"""Keep numba's on-disk cache of the simulator coherent with its sources.

numba's ``cache=True`` checks only the timestamp of the file defining each compiled function,
so the fused loop in ``kernel.py`` would keep running stale machine code after an edit of
``model.py`` or a control law it inlines. :func:`ensure_fresh` hashes every simulator source
that defines compiled code and drops the cache files when the hash changes.
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
from pathlib import Path

log = logging.getLogger("tarspot.sim")

_ROOT = Path(__file__).resolve().parent
_STAMP = "tarspot-sim-jit.stamp"


#: the modules whose compiled functions the fused loop inlines
_MODULES = ("model", "kernel", "estimator", "disturbance")


def _sources() -> list[Path]:
    return [_ROOT / f"{m}.py" for m in _MODULES] + sorted((_ROOT / "control").glob("*.py"))


def ensure_fresh() -> None:
    """Delete the simulator's numba cache files if any compiled source changed."""
    h = hashlib.sha256()
    for p in _sources():
        try:
            data = p.read_bytes()
        except OSError:
            continue
        if b"numba.njit" in data:
            h.update(p.name.encode() + b"\0" + data)
    digest = h.hexdigest()
    cache = _ROOT / "__pycache__"
    stamp = cache / _STAMP
    try:
        if stamp.read_text().strip() == digest:
            return
    except OSError:
        pass
    n = 0
    targets = [(cache, m) for m in _MODULES] + [
        (_ROOT / "control" / "__pycache__", p.stem) for p in (_ROOT / "control").glob("*.py")
    ]
    for d, module in targets:
        for pattern in (f"{module}.*.nbi", f"{module}.*.nbc"):
            for f in d.glob(pattern):
                with contextlib.suppress(OSError):
                    f.unlink()
                    n += 1
    with contextlib.suppress(OSError):
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest + "\n")
    if n:
        log.info("simulator sources changed: dropped %d stale numba cache files", n)
