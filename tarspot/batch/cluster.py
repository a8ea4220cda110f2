"""Getting a Dask client: a LocalCluster on this machine, or an existing scheduler.

Dask is an optional dependency (``pip install "tarspot[dask]"``); it is imported only inside the
functions here, so importing :mod:`tarspot.batch` (manifest parsing, the reduce) never needs it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from tarspot.errors import DependencyError, InputError

log = logging.getLogger(__name__)

INSTALL_HINT = 'tarspot batch needs Dask: pip install "tarspot[dask]"'


def require_dask() -> None:
    """Raise :class:`DependencyError` with the install command when dask.distributed is missing."""
    try:
        import dask  # noqa: F401
        import distributed  # noqa: F401
    except ImportError as e:
        missing = getattr(e, "name", None) in ("dask", "distributed")
        raise DependencyError(INSTALL_HINT if missing else f"{INSTALL_HINT} ({e})") from None


@dataclass(frozen=True)
class ClusterInfo:
    """What the client is connected to.

    Attributes
    ----------
    address : str
        Scheduler address (``tcp://host:port``).
    local : bool
        True when tarspot started the cluster (a LocalCluster) and will shut it down.
    n_workers, n_threads : int
        Workers and total worker threads at connection time.
    dashboard : str or None
        Dashboard URL when the scheduler serves one (needs ``bokeh``), else None.
    """

    address: str
    local: bool
    n_workers: int
    n_threads: int
    dashboard: str | None


def default_workers() -> int:
    """Workers for a LocalCluster: the CPUs this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def scheduler_from_env() -> str | None:
    """The scheduler address configured outside tarspot (``DASK_SCHEDULER_ADDRESS`` or dask config)."""
    env = os.environ.get("DASK_SCHEDULER_ADDRESS", "").strip()
    if env:
        return env
    try:
        import dask.config
    except ImportError:
        return None

    addr = dask.config.get("scheduler-address", None) or dask.config.get("scheduler_address", None)
    return str(addr) if addr else None


def _dashboard_url(client: Any, *, local: bool) -> str | None:
    # Without bokeh a local scheduler still serves /health and /metrics on "dashboard": not a
    # dashboard a user can open. A remote scheduler's own installation is unknown: trust it.
    if local and importlib.util.find_spec("bokeh") is None:
        return None
    try:
        services = client.scheduler_info().get("services", {}) or {}
    except Exception:  # pragma: no cover - scheduler vanished
        return None
    if "dashboard" not in services:
        return None
    try:
        return str(client.dashboard_link)
    except Exception:  # pragma: no cover
        return None


def local_cluster_config(*, dashboard: bool) -> dict[str, Any]:
    """Dask settings for the LocalCluster tarspot starts: its tasks take seconds to minutes.

    Every scheduler, nanny and worker checks its event loop every 20 ms by default and a worker
    samples its task threads every 10 ms for the dashboard's profile page; with two workers that
    costs an idle cluster ~0.09 core (measured: 0.035 with the settings below), taken from the
    analyses. A health check per second is plenty here; the profiler and a 2 Hz system monitor
    only feed a dashboard, so they are kept only when one is served and bokeh can draw it.
    """
    cfg: dict[str, Any] = {
        "distributed.admin.tick.interval": "1s",
        # Dask's nanny sets MALLOC_TRIM_THRESHOLD_=65536 for its workers, which turns off glibc's
        # adaptive mmap threshold: every frame-sized numpy buffer is then mmap'ed, page-faulted
        # and unmapped again. Measured on a 60 s 640x360 flight single-threaded: 0.22-0.34 s of
        # system time per flight with it, 0.03-0.09 s without, same user time.
        "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
    }
    if not (dashboard and importlib.util.find_spec("bokeh") is not None):
        cfg["distributed.worker.profile.enabled"] = False
        cfg["distributed.admin.system-monitor.interval"] = "5s"
    return cfg


@contextlib.contextmanager
def open_client(
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    dashboard: bool = True,
    memory_limit: str | float | None = "auto",
    connect_timeout_s: float = 20.0,
    wait_for_workers_s: float = 60.0,
) -> Iterator[tuple[Any, ClusterInfo]]:
    """A ``distributed.Client`` for the batch, closed (and a local cluster shut down) on exit.

    Parameters
    ----------
    workers : int, optional
        Start a LocalCluster with this many single-threaded worker processes (default: one per
        CPU). Not allowed together with an external scheduler.
    scheduler : str, optional
        Attach to this scheduler (``tcp://host:8786``). Default: ``DASK_SCHEDULER_ADDRESS`` / the
        dask config key ``scheduler-address``; with neither, a LocalCluster is started.
    dashboard : bool
        Serve the dashboard of a LocalCluster on a free port (a usable page needs bokeh).
    memory_limit
        Per-worker memory limit of a LocalCluster (dask's syntax, ``"auto"`` splits RAM).
    connect_timeout_s, wait_for_workers_s : float
        How long to wait for an external scheduler, and for it to have at least one worker.

    Yields
    ------
    (client, ClusterInfo)
    """
    require_dask()
    from distributed import Client, LocalCluster

    address = scheduler or scheduler_from_env()
    if address and workers is not None and scheduler:
        raise InputError(
            "--workers starts a local cluster; with --scheduler the cluster's own workers are used"
        )
    if address:
        if workers is not None:
            log.warning("DASK_SCHEDULER_ADDRESS=%s is set: attaching to it, --workers ignored", address)
        try:
            client = Client(address, timeout=connect_timeout_s, set_as_default=False)
        except (OSError, TimeoutError) as e:
            raise InputError(f"cannot reach the Dask scheduler at {address}: {e}") from None
        try:
            try:
                client.wait_for_workers(1, timeout=wait_for_workers_s)
            except TimeoutError:
                raise InputError(
                    f"the Dask scheduler at {address} has no workers after {wait_for_workers_s:.0f} s"
                    " (start some with: dask worker " + address + ")"
                ) from None
            yield client, _info(client, address=address, local=False)
        finally:
            client.close()
        return
    n = default_workers() if workers is None else int(workers)
    if n < 1:
        raise InputError(f"--workers must be at least 1, got {n}")
    import dask.config

    with dask.config.set(local_cluster_config(dashboard=dashboard)):
        # the nannies keep this config for the workers they (re)start
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            # Always a free port: several batches (or test processes) on one machine must not
            # collide. ``None`` does not disable the scheduler's HTTP server in current
            # distributed (it still binds :8787 and warns when that is taken); without
            # --dashboard we just don't advertise it.
            dashboard_address=":0",
            memory_limit=memory_limit,
            scheduler_port=0,
        )
    try:
        client = Client(cluster, set_as_default=False)
        try:
            info = _info(client, address=str(cluster.scheduler_address), local=True)
            if not dashboard:
                info = dataclasses.replace(info, dashboard=None)
            yield client, info
        finally:
            client.close()
    finally:
        cluster.close()


def _info(client: Any, *, address: str, local: bool) -> ClusterInfo:
    nthreads = client.nthreads()  # {worker address: threads}; scheduler_info() truncates the list
    return ClusterInfo(
        address=address,
        local=local,
        n_workers=len(nthreads),
        n_threads=int(sum(nthreads.values())),
        dashboard=_dashboard_url(client, local=local),
    )
