"""Many flights at once on Dask: manifest, one task per flight, a reduce per field, batch index.

Importing this package does not import Dask (only :func:`open_client` and :func:`run_batch` need
it, and import it when called), so manifest parsing and the field merge work without the extra.

Typical use::

    from tarspot.batch import open_client, read_manifest, run_batch

    manifest = read_manifest("season.toml")
    with open_client(workers=4) as (client, info):
        result = run_batch(manifest, "out/season", client=client, cluster=info)
    print(result.summary())
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from tarspot.batch.manifest import FlightSpec, Manifest, read_manifest

if TYPE_CHECKING:  # pragma: no cover
    from tarspot.batch.cluster import ClusterInfo, open_client
    from tarspot.batch.engine import BatchResult, BatchStatus, run_batch
    from tarspot.batch.reduce import FieldOutcome
    from tarspot.batch.tasks import FlightOutcome

__all__ = [
    "BatchResult",
    "BatchStatus",
    "ClusterInfo",
    "FieldOutcome",
    "FlightOutcome",
    "FlightSpec",
    "Manifest",
    "open_client",
    "read_manifest",
    "run_batch",
]

_LAZY = {
    "ClusterInfo": "tarspot.batch.cluster",
    "open_client": "tarspot.batch.cluster",
    "BatchResult": "tarspot.batch.engine",
    "BatchStatus": "tarspot.batch.engine",
    "run_batch": "tarspot.batch.engine",
    "FieldOutcome": "tarspot.batch.reduce",
    "FlightOutcome": "tarspot.batch.tasks",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'tarspot.batch' has no attribute {name!r}")
