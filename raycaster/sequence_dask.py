"""A sequence's frames on Dask (``distributed``): a local cluster of processes, or a running scheduler.

Imported only for ``--scheduler local`` and ``tcp://HOST:PORT`` (and a given
client), so that ``sync`` needs no Dask. Dask does the scheduling; this module
only ships the scene once, refuses workers that would draw other pixels, and
collects frames as they finish (``docs/sequences.md``):

- the :class:`~raycaster.sequence.ScenePayload` goes to every worker once, as a
  Dask worker plugin (a worker that joins later, such as one restarted after a
  crash, gets it too), which writes its files into a private folder;
- each worker is checked before any frame: the client's and worker's Dask
  versions (``Client.get_versions(check=True)``), then raycaster's own
  fingerprint (the versions that decide pixels) and a canary render whose
  pixels must equal the client's; every frame's result carries both again, so
  a replacement worker is checked too;
- a worker lost mid-frame: Dask reschedules its frames on the others, up to
  :data:`ALLOWED_FAILURES` times per frame (``distributed.scheduler.allowed-failures``);
  a frame that raises is retried :data:`RETRIES` times; one the scene refuses is
  not retried and stops the job with the scene's message.
"""

from __future__ import annotations

import contextlib
import logging
import time
import uuid
from collections.abc import Callable, Mapping

from distributed import Client, LocalCluster, as_completed
from distributed.diagnostics.plugin import WorkerPlugin

from . import sequence as seq
from .errors import SceneError

__all__ = ["ALLOWED_FAILURES", "RETRIES", "local_threads", "run_on_dask"]

#: Retries of a frame whose task raised (an OSError on a worker's disk, say): Dask's ``retries=``.
RETRIES = 2
#: How many workers may die running one frame before the job fails (``distributed.scheduler.allowed-failures``);
#: set on the local cluster's scheduler; a ``tcp://`` scheduler has its own (Dask's default is 3 too).
ALLOWED_FAILURES = 3


class _PayloadPlugin(WorkerPlugin):
    """Puts the scene on each worker once: its tables and files, installed by digest."""

    def __init__(self, payload: seq.ScenePayload) -> None:
        self.payload = payload

    def setup(self, worker) -> None:
        seq.install_payload(self.payload)

    def teardown(self, worker) -> None:
        seq.uninstall_payload(self.payload.digest)


def _check_worker(threads: int | None) -> tuple[dict, str]:
    """A worker's fingerprint and canary digest (run there, before any frame)."""
    if threads is not None:
        seq.configure_threads(threads)
    return seq.fingerprint(), seq.canary_digest()


def local_threads(workers: int, threads: int | None) -> int:
    """Threads per frame on a local cluster of ``workers`` processes: as given, else the cores shared out."""
    from .schedule import default_threads

    return threads if threads is not None else max(1, default_threads() // workers)


def _start_local(workers: int, threads: int) -> tuple[LocalCluster, Client]:
    """A cluster of ``workers`` processes, one Dask thread each, its libraries held to ``threads``."""
    import dask

    # Read when numba and OpenImageIO are imported: set in each worker's
    # environment before it starts (configure_threads sets OpenImageIO's and Embree's again).
    env = {name: str(threads) for name in ("NUMBA_NUM_THREADS", "OPENIMAGEIO_THREADS", "OMP_NUM_THREADS")}
    # Only CRITICAL from the cluster's own loggers (its worker processes share this
    # process's stderr): at ERROR, a worker whose scheduler closed first on Ctrl-C
    # printed a heartbeat traceback after the one-line stop message. Every failure
    # that matters reaches the client as a future's error, which the CLI reports in one line.
    with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES}):
        cluster = LocalCluster(
            n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
            env=env, silence_logs=logging.CRITICAL,
        )  # fmt: skip
    return cluster, Client(cluster)


def _connect(address: str, timeout: float) -> Client:
    try:
        client = Client(address, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        raise seq.SequenceError(
            f"--scheduler {address}: cannot reach a Dask scheduler within {timeout:g} s ({type(exc).__name__})"
        ) from None
    try:
        client.wait_for_workers(1, timeout=timeout)
    except (OSError, TimeoutError):
        client.close()
        raise seq.SequenceError(f"--scheduler {address}: the scheduler has no workers after {timeout:g} s") from None
    return client


def _check_workers(client: Client, threads: int | None) -> int:
    """Refuse the cluster if a worker's versions or canary pixels differ from this process's; the worker count."""
    try:
        client.get_versions(check=True)
    except ValueError as exc:
        first = str(exc).strip().splitlines()[0]
        raise seq.SequenceError(
            f"workers refused: their Dask or Python versions differ from this client's: {first}"
        ) from None
    want_fp, want_canary = seq.fingerprint(), seq.canary_digest()
    addresses = list(client.scheduler_info()["workers"])
    futures = {
        a: client.submit(_check_worker, threads, workers=[a], allow_other_workers=False, pure=False, key=f"check-{a}")
        for a in addresses
    }
    for address, fut in futures.items():
        fp, canary = fut.result()
        _refuse_if_different(address, fp, canary, want_fp, want_canary)
    return len(addresses)


def _refuse_if_different(worker: str, fp: dict, canary: str, want_fp: dict, want_canary: str) -> None:
    if fp != want_fp:
        diff = ", ".join(f"{k} {fp.get(k)} (here {v})" for k, v in want_fp.items() if fp.get(k) != v)
        raise seq.SequenceError(f"worker {worker} refused: its versions differ from this client's: {diff}")
    if canary != want_canary:
        raise seq.SequenceError(
            f"worker {worker} refused: its render of the canary scene differs from this client's "
            "(another build of a library, or another CPU's arithmetic)"
        )


def run_on_dask(
    payload: seq.ScenePayload,
    todo: list[seq.FramePlan],
    settings: Mapping,
    finished: Callable,
    cancel,
    *,
    client: Client | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    timeout: float = 10.0,
) -> int:
    """Render ``todo`` on Dask workers; ``finished(plan, sha256, seconds, worker, builds)`` as each frame is written.

    Returns
    -------
    int
        The number of workers.
    """
    own_cluster = None
    own_client = None
    settings = dict(settings)
    if client is None:
        if scheduler == "local":
            n = workers if workers is not None else max(1, min(len(todo), seq_default_workers()))
            settings["threads"] = local_threads(n, settings.get("threads"))
            own_cluster, client = _start_local(n, settings["threads"])
            own_client = client
        elif isinstance(scheduler, str) and scheduler.startswith("tcp://"):
            own_client = client = _connect(scheduler, timeout)
        else:
            raise seq.SequenceError(f"--scheduler: expected sync, local or tcp://HOST:PORT, got {scheduler!r}")
    name = f"raycaster-scene-{payload.digest[:16]}-{uuid.uuid4().hex[:8]}"
    futures: dict = {}
    try:
        client.register_plugin(_PayloadPlugin(payload), name=name)
        n_workers = _check_workers(client, settings.get("threads"))
        want_fp, want_canary = seq.fingerprint(), seq.canary_digest()
        if not todo:
            return n_workers
        suffix = todo[0].output.suffix
        for plan in todo:
            fut = client.submit(
                seq.render_frame, payload.digest, plan.edits, suffix, settings, key=f"{name}-frame-{plan.index}",
                pure=False, retries=RETRIES, priority=-plan.index,
            )  # fmt: skip
            futures[fut] = plan
        pending = as_completed(list(futures))
        while not pending.is_empty():
            batch = pending.next_batch(block=False)
            if not batch:
                if cancel.is_set():
                    raise KeyboardInterrupt
                time.sleep(0.05)
                continue
            for fut in batch:
                plan = futures[fut]
                try:
                    res = fut.result()
                except Exception as exc:  # a frame that failed after Dask's retries: say which, in one line
                    raise seq.SequenceError(
                        f"frame {plan.index}: failed on the workers after {RETRIES} retries: "
                        f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
                    ) from None
                if "error" in res:
                    raise SceneError(res["error"])
                _refuse_if_different(res["worker"], res["fingerprint"], res["canary"], want_fp, want_canary)
                sha = seq.write_frame(plan.output, res["data"])
                finished(plan, sha, res["seconds"], res["worker"], res.get("builds"))
                if cancel.is_set():
                    raise KeyboardInterrupt
        return n_workers
    finally:
        if futures:
            with contextlib.suppress(Exception):
                client.cancel(list(futures))
        with contextlib.suppress(Exception):
            client.unregister_worker_plugin(name)
        if own_client is not None:
            with contextlib.suppress(Exception):
                own_client.close()
        if own_cluster is not None:
            with contextlib.suppress(Exception):
                own_cluster.close()


def seq_default_workers() -> int:
    """Worker processes of a local cluster by default: one per core this process may use."""
    from .schedule import default_threads

    return default_threads()
