"""Fixtures of the cosim tests: a Dask cluster (a scheduler and two workers, separate processes)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
from support import WAIT, default_signals


def _start(cmd, log):
    return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                            preexec_fn=default_signals)


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGTERM)  # its own session: the nanny and the worker it started
            except ProcessLookupError:
                pass
    for p in procs:
        try:
            p.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(timeout=10)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    pytest.importorskip("distributed")
    d = tmp_path_factory.mktemp("dask")
    sched_file = d / "scheduler.json"
    log = open(d / "cluster.log", "w")
    procs = [_start([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0",
                     "--scheduler-file", str(sched_file), "--no-dashboard"], log)]
    try:
        deadline = time.monotonic() + WAIT
        while not sched_file.is_file() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert sched_file.is_file(), (d / "cluster.log").read_text()
        for i in range(2):
            procs.append(_start([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                                 str(sched_file), "--nworkers", "1", "--nthreads", "1", "--no-dashboard",
                                 "--local-directory", str(d / f"w{i}")], log))
        address = json.loads(sched_file.read_text())["address"]
        from distributed import Client

        with Client(address, timeout=f"{WAIT:.0f}s") as c:
            c.wait_for_workers(2, timeout=WAIT)
        yield address
    finally:
        _stop(procs[::-1])
        log.close()
