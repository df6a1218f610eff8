"""Where the points of a sweep (or a study) run: a local pool of processes, or a Dask distributed cluster.

Both take the tasks (one dict each) and call ``function(task)`` on them in the workers, by default
the sweep's :func:`cosim.sweep.worker.run_point` (one point), and ``finished(record)`` in the
calling process as each task ends, in the order they end.  A task that could not run at all (a
worker died, the cluster lost it) is ``failed(task, error)``, by default the sweep's record with
``infra`` set.
"""

from __future__ import annotations

import os
import signal
import threading
from pathlib import Path

from ..errors import UserError
from .worker import WORKER_STOP_TIMEOUT, failed_metrics, one_line, run_point, warm_up, worker_init

_SINGLE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def raise_interrupt(signum, _frame) -> None:
    """A SIGTERM handler that stops like Ctrl-C."""
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _infra_record(task: dict, error: str) -> dict:
    return {"id": task["id"], "key": task["key"], "error": error, "infra": True, "metrics": failed_metrics(error)}


def _fmu_blobs(tasks: list[dict]) -> dict:
    """sha -> bytes of each FMU file (or variant) the sweep's tasks use, each once."""
    files = {f["sha"]: f["path"] for t in tasks for f in t["fmus"].values()}
    return {sha: Path(path).read_bytes() for sha, path in files.items()}


def start_pool(workers: int | None, n_tasks: int, *, initializer=worker_init, warm_up=warm_up):
    """The local pool of :func:`run_local`, started now: ``workers`` processes (default: the CPUs
    available, at most ``n_tasks``), ``spawn`` context, one thread each; ``initializer`` runs once in
    each (a module-level function), then ``warm_up`` (imports what a task needs), so that the
    workers start while the caller still checks its tasks."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    if workers is not None and workers < 1:
        raise UserError(f"--workers must be >= 1, got {workers}")
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    n = max(1, min(workers or cpus, n_tasks))
    ctx = multiprocessing.get_context("spawn")
    saved = {k: os.environ.get(k) for k in _SINGLE_THREAD}
    os.environ.update({k: v for k, v in _SINGLE_THREAD.items() if saved[k] is None})  # as Dask workers do
    try:
        ex = ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=initializer)
        if warm_up is not None:
            for _ in range(n):
                ex.submit(warm_up)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
    return ex


def run_local(tasks: list[dict], workers: int | None, finished, *, function=run_point,
              initializer=worker_init, failed=_infra_record, pool=None) -> None:
    """``workers`` processes (default: the CPUs available), ``spawn`` context, one thread each;
    ``initializer`` runs once in each (a module-level function, as ``function``).  ``pool``: one
    :func:`start_pool` started (it is shut down here)."""
    import multiprocessing
    from concurrent.futures import as_completed

    ex = pool if pool is not None else start_pool(workers, len(tasks), initializer=initializer, warm_up=None)
    try:
        futs = {ex.submit(function, t): t for t in tasks}
        for f in as_completed(futs):
            try:
                rec = f.result()
            except Exception as e:  # noqa: BLE001 - a worker died: record, retried on rerun
                rec = failed(futs[f], f"worker failed: {one_line(e)}")
            finished(rec)
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        workers_now = multiprocessing.active_children()
        for p in workers_now:  # SIGTERM: each worker ends its point after the current step, closing its FMUs
            p.terminate()
        for p in workers_now:
            p.join(WORKER_STOP_TIMEOUT)
            if p.is_alive():
                p.kill()
        raise
    finally:
        ex.shutdown(wait=True)


def run_dask(address: str, tasks: list[dict], finished, *, function=run_point, shared=_fmu_blobs,
             failed=_infra_record) -> None:
    """On the Dask scheduler at ``address``.  ``shared(tasks)`` (or None: nothing) is scattered once
    to every worker and passed to ``function`` after the task: for the sweep, the FMU files (each
    once, by its SHA-256), which a worker writes to a local folder the first time it needs them."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UserError("--scheduler needs dask.distributed: pip install 'ihmpc-pendulum[dask]' "
                        "(or pip install dask distributed)") from None
    try:
        client = Client(address, timeout="20s")
    except (OSError, TimeoutError) as e:
        raise UserError(f"cannot connect to the Dask scheduler at {address}: {one_line(e)}") from None
    try:
        try:
            client.wait_for_workers(1, timeout=60)
        except TimeoutError:
            raise UserError(f"no Dask worker connected to {address} within 60 s") from None
        extra = []
        if shared is not None:
            [data] = client.scatter([shared(tasks)], broadcast=True, hash=False)
            extra = [data]
        futs = {client.submit(function, t, *extra, pure=False): t for t in tasks}
        try:
            for f in as_completed(futs):
                try:
                    rec = f.result()
                except Exception as e:  # noqa: BLE001 - KilledWorker, lost connection: retried on rerun
                    rec = failed(futs[f], f"task failed on the cluster: {one_line(e)}")
                finished(rec)
        except BaseException:
            client.cancel(list(futs))
            raise
    finally:
        client.close()
