"""The executors a sweep runs on: ``local`` (a process pool here) and
``dask`` (Dask distributed, imported only when it is used); both take
``submit(fn, arg, key)``, ``wait(pending)`` and ``close()``."""

from __future__ import annotations

import concurrent.futures
import concurrent.futures.process
import contextlib
import logging
import multiprocessing
import os
import signal
import socket
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from typing import Any

from objectmap.sweep.spec import SweepError


# -------------------------------------------------------------- executors
def _exit_on_interrupt(signum: int, frame: Any) -> None:
    os._exit(130)


def _quiet_interrupt() -> None:
    """Ctrl-C reaches the whole process group. A worker then just exits: its
    run has no ``done`` marker (and every file it wrote is whole, written
    atomically), so the next invocation redoes it; the client reports the
    interruption once instead of every worker printing a traceback."""
    signal.signal(signal.SIGINT, _exit_on_interrupt)


@contextlib.contextmanager
def _children_ignore_interrupts() -> Iterator[None]:
    """Processes started in here begin with SIGINT ignored (an ignored signal
    stays ignored across exec), so a Ctrl-C while a worker is still importing
    cannot print its traceback; :func:`_quiet_interrupt` then takes over."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


class _LocalExecutor:
    """A process pool on this machine. Spawned, not forked: the client may
    hold threads (progress bar, a Dask client in the same program) that a fork
    would copy in a broken state."""

    name = "local"

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool = self._new_pool()

    def _new_pool(self) -> concurrent.futures.ProcessPoolExecutor:
        return concurrent.futures.ProcessPoolExecutor(
            max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_quiet_interrupt
        )

    def submit(self, fn: Callable, arg: Any, key: str):
        with _children_ignore_interrupts():  # the pool starts its processes in submit
            try:
                return self._pool.submit(fn, arg)
            except concurrent.futures.process.BrokenProcessPool:
                # A worker died (killed, out of memory): the runs it took down are
                # recorded as failed; the rest continue in a fresh pool.
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._new_pool()
                return self._pool.submit(fn, arg)

    def wait(self, pending: set) -> set:
        done, _ = concurrent.futures.wait(pending, return_when=concurrent.futures.FIRST_COMPLETED)
        return done

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


DASK_EXTRA = "pip install 'objectmap[distributed]'"


class _DaskExecutor:
    """Dask distributed: a LocalCluster on 127.0.0.1 (never every interface:
    a Dask scheduler runs whatever code it is sent), or an existing cluster."""

    name = "dask"

    def __init__(self, workers: int, scheduler: str | None, connect_timeout_s: float = 20.0) -> None:
        try:
            import distributed
        except ImportError as exc:
            raise SweepError(
                f"--executor dask needs Dask distributed, which is not installed ({exc}); install the optional extra: {DASK_EXTRA}"
            ) from None
        self._distributed = distributed
        self._cluster = None
        if scheduler is None:
            self._cluster = distributed.LocalCluster(
                n_workers=workers,
                threads_per_worker=1,  # one run per process: runs are CPU-bound Python
                processes=True,
                host="127.0.0.1",
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self._client = distributed.Client(self._cluster)
        else:
            _probe_scheduler(scheduler, connect_timeout_s)
            try:
                self._client = distributed.Client(scheduler, timeout=f"{connect_timeout_s}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise SweepError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler there: {exc}") from None
        self._session = uuid.uuid4().hex[:8]

    def submit(self, fn: Callable, arg: Any, key: str):
        # A readable key per session: a long-lived scheduler may still know an older one.
        return self._client.submit(fn, arg, key=f"objectmap-{key}-{self._session}", pure=False, retries=0)

    def wait(self, pending: set) -> set:
        done, _ = self._distributed.wait(list(pending), return_when="FIRST_COMPLETED")
        return set(done)

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()


Executor = _LocalExecutor | _DaskExecutor

#: A scheduler sends its handshake as soon as a connection opens: milliseconds on a LAN.
HANDSHAKE_TIMEOUT_S = 10.0


def _probe_scheduler(address: str, timeout_s: float) -> None:
    """Refuse a ``tcp://`` scheduler address that does not answer like a Dask
    scheduler, within ``timeout_s`` to connect and :data:`HANDSHAKE_TIMEOUT_S`
    for its handshake. Dask's own connect hangs for ever on a port that
    accepts and never speaks, or speaks another protocol (HTTP, ssh ...)."""
    scheme, _, rest = address.rpartition("://")
    if scheme not in ("", "tcp"):
        return  # tls://, ws://, ucx://: the client's own timeout is all there is
    host, _, port_text = rest.rpartition(":")
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        raise SweepError(f"--scheduler {address}: expected tcp://HOST:PORT (Dask's default port is 8786)") from None
    try:
        sock = socket.create_connection((host or "127.0.0.1", port), timeout=timeout_s)
    except TimeoutError:
        raise SweepError(f"--scheduler {address}: cannot connect to a Dask scheduler there: no answer within "
                         f"{timeout_s:g} s (the wrong host, or a firewall?)") from None
    except OSError as exc:
        raise SweepError(f"--scheduler {address}: cannot connect to a Dask scheduler there: "
                         f"{exc.strerror or exc}") from None
    data = b""
    wait = min(timeout_s, HANDSHAKE_TIMEOUT_S)
    deadline = time.monotonic() + wait
    with sock:
        while b"compression" not in data and len(data) < 4096:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            sock.settimeout(left)
            try:
                chunk = sock.recv(4096)
            except (TimeoutError, OSError):
                break
            if not chunk:
                break
            data += chunk
    if b"compression" in data:
        return
    said = ("closed the connection without a word" if not data and time.monotonic() < deadline
            else f"sent nothing in {wait:g} s" if not data
            else "speaks HTTP" if data.startswith(b"HTTP") or data.lstrip().startswith(b"<")
            else f"sent something else ({data[:24]!r})")
    raise SweepError(f"--scheduler {address}: accepts connections but {said}: not a Dask scheduler "
                     "(its default port is 8786; 8787 is its dashboard, which speaks HTTP)")


def make_executor(
    kind: str, workers: int | None = None, scheduler: str | None = None, *, connect_timeout_s: float = 20.0
) -> Executor:
    """``local`` or ``dask`` with ``workers`` processes (default: CPU count;
    ignored with a ``scheduler``, whose cluster has its own workers); close it
    with ``.close()``."""
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise SweepError(f"--workers {workers}: expected at least 1")
    if kind == "local":
        if scheduler is not None:
            raise SweepError("--scheduler is for --executor dask")
        return _LocalExecutor(workers)
    if kind == "dask":
        return _DaskExecutor(workers, scheduler, connect_timeout_s)
    raise SweepError(f"--executor {kind!r}: expected local or dask")
