"""A local process pool that stops when asked, and whose workers never outlive their driver; the Ray
driver beside it.

:func:`run_pool` runs ``fn(*args)`` for every task on ``workers`` processes and hands each result
to ``on_result`` in the driver as it arrives. It is the one pool of the project (shard generation,
evaluation runs); :func:`run_ray` does the same on a Ray cluster. Both run their workers in
:data:`SINGLE_THREAD_ENV` when the caller passes it (every caller does: results must not depend on
thread counts, and a machine's cores are shared by the workers, not by each worker's threads).

The pool:

* **Ctrl-C / SIGTERM** in the driver (a ``KeyboardInterrupt``, or :class:`Interrupted` raised by
  the command line's SIGTERM handler): queued tasks are dropped, running workers are terminated
  (SIGTERM, then SIGKILL after ``grace`` seconds) and joined, and the exception propagates.
  Workers ignore SIGINT themselves, so a terminal's Ctrl-C (sent to the whole process group)
  prints no traceback per worker; the driver stops them.
* **The driver dies** (even by SIGKILL): each worker holds the read end of a pipe whose only
  write end is the driver's; a watchdog thread in the worker sees end-of-file and exits the
  worker at once (``os._exit``), whatever it is doing. The fork server exits on its own when the
  driver is gone.
* **A task raises**: the remaining tasks are cancelled the same way and the task's exception is
  re-raised in the driver (same type, the worker's traceback attached as its ``__cause__``).
* **A worker dies** without a result (killed, out of memory): ``RuntimeError`` naming its exit code.

Tasks may send progress to the driver with :func:`report` (``on_message`` gets each item).
Workers start from a ``forkserver`` (``spawn`` where there is none) that imports ``preload``
once; ``env`` is set in the driver while the pool runs, so the fork server and the workers
inherit it when they start (for example single-threaded BLAS).
"""

from __future__ import annotations

import contextlib
import os
import queue as queue_mod
import signal
import socket
import threading
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

__all__ = ["Interrupted", "SINGLE_THREAD_ENV", "report", "run_pool", "run_ray", "deferred_signals"]

#: exit status of a worker whose driver went away
EXIT_ORPHANED = 75

#: the environment of a worker process: one thread for OpenMP (torch), every BLAS, numexpr and blosc;
#: ``LP_NUM_THREADS=0``: Mesa's llvmpipe (OSMesa) renders in the calling thread
SINGLE_THREAD_ENV: Mapping[str, str] = {
    "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1", "BLOSC_NTHREADS": "1", "LP_NUM_THREADS": "0",
}


class Interrupted(KeyboardInterrupt):
    """A stop request by signal (SIGTERM, or SIGINT), raised in the main thread; ``signum`` says which."""

    def __init__(self, signum: int = signal.SIGINT) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


class _RemoteTraceback(Exception):
    def __init__(self, text: str) -> None:
        super().__init__(text)
        self.text = text

    def __str__(self) -> str:
        return self.text


_OUT: Any = None  # the result queue, in a worker


def report(item: Any) -> None:
    """From inside a task: send ``item`` to the driver's ``on_message``. Does nothing outside a pool."""
    if _OUT is not None:
        _OUT.put(("msg", None, item))


def _watch_driver(conn: Any) -> None:
    try:
        conn.recv_bytes()  # the driver never sends: this returns only when its end is closed
    except (EOFError, OSError):
        pass
    os._exit(EXIT_ORPHANED)


def _worker_main(fn: Callable[..., Any], tasks: Any, out: Any, driver_conn: Any,
                 initializer: Callable[..., Any] | None, initargs: tuple) -> None:
    global _OUT
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the driver decides when workers stop
    threading.Thread(target=_watch_driver, args=(driver_conn,), daemon=True, name="omnifit-driver-watch").start()
    _OUT = out
    if initializer is not None:
        initializer(*initargs)
    while True:
        item = tasks.get()
        if item is None:
            break
        index, args = item
        try:
            result = fn(*args)
        except BaseException as e:  # noqa: BLE001 - every failure goes back to the driver
            tb = traceback.format_exc()
            try:
                import pickle

                pickle.dumps(e)
                out.put(("err", index, (e, tb)))
            except Exception:  # an exception that cannot be pickled
                out.put(("err", index, (RuntimeError(f"{type(e).__name__}: {e}"), tb)))
            continue
        out.put(("ok", index, result))
    out.close()
    out.join_thread()


@contextlib.contextmanager
def _environment(env: Mapping[str, str]):
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _context(preload: Sequence[str]):
    import multiprocessing as mp

    try:
        ctx = mp.get_context("forkserver")
    except ValueError:
        return mp.get_context("spawn")
    if preload:
        ctx.set_forkserver_preload(list(preload))
    return ctx


def _stop(procs: list, grace: float) -> None:
    """Terminate and reap every started worker: SIGTERM, then SIGKILL after ``grace`` seconds."""
    started = [p for p in procs if p.pid is not None]
    for p in started:
        if p.is_alive():
            p.terminate()
    for p in started:
        p.join(grace)
        if p.is_alive():
            p.kill()
            p.join(5.0)


def _children(pid: int) -> list[int]:
    """Pids of the live children of ``pid`` (from /proc; empty where there is none)."""
    kids = []
    with contextlib.suppress(OSError):
        for d in os.listdir("/proc"):
            if not d.isdigit():
                continue
            try:
                with open(f"/proc/{d}/stat", "rb") as f:
                    fields = f.read().rsplit(b")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != b"Z":
                kids.append(int(d))
    return kids


def _stop_fork_server() -> None:
    """Kill multiprocessing's fork server and the workers it forked (it restarts on the next pool's first worker).

    Used when a pool is aborted: a server still importing its preload modules would otherwise
    finish them, then fork the worker whose start was interrupted, before the driver can exit.
    A worker forked just before the abort, whose pid the driver never read, would still be
    unpickling its arguments when the driver exits and removes the queues' semaphores, and print
    a traceback: the server is stopped first (so it forks no more), then its children left get
    SIGKILL. Call it after :func:`_stop`: once the server is gone, the workers' exit status can no
    longer be read (multiprocessing then reports 255 for a live worker).
    """
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    pid = getattr(server, "_forkserver_pid", None)
    if not pid:
        return
    with contextlib.suppress(OSError):
        os.kill(pid, signal.SIGSTOP)
        kids = _children(pid)
        os.kill(pid, signal.SIGKILL)
        for kid in kids:
            with contextlib.suppress(OSError):
                os.kill(kid, signal.SIGKILL)


@contextlib.contextmanager
def deferred_signals(signums: tuple[int, ...] = (signal.SIGINT, signal.SIGTERM)):
    """Hold back SIGINT / SIGTERM for the duration of the block, then act on the first one that came.

    A ``multiprocessing.Queue.put`` takes the queue's (non-reentrant) lock; a ``KeyboardInterrupt``
    raised while the lock is held leaves it held, and the pool's ``close()`` in the clean-up then
    waits for it forever (seen: a driver hung after Ctrl-C during start-up on a loaded machine).
    Inside the block the handlers only record the signal; on leaving it the recorded signal's own
    handler runs (so Ctrl-C raises ``KeyboardInterrupt`` and the command line's SIGTERM handler
    raises :class:`Interrupted`, just after the block). Outside the main thread (where handlers
    cannot be set) the block runs as it is.
    """
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[tuple[int, object]] = []
    previous = {n: signal.getsignal(n) for n in signums}

    def hold(signum, frame):
        caught.append((signum, frame))

    for n in signums:
        signal.signal(n, hold)
    try:
        yield
    finally:
        for n, h in previous.items():
            signal.signal(n, h)
    if caught:
        signum, frame = caught[0]
        handler = previous[signum]
        if callable(handler):
            handler(signum, frame)
        elif handler == signal.SIG_DFL:
            signal.raise_signal(signum)


def run_pool(
    fn: Callable[..., Any],
    tasks: Iterable[tuple],
    workers: int,
    on_result: Callable[[int, Any], None],
    on_message: Callable[[Any], None] | None = None,
    *,
    initializer: Callable[..., Any] | None = None,
    initargs: tuple = (),
    preload: Sequence[str] = (),
    env: Mapping[str, str] | None = None,
    poll: float = 0.2,
    grace: float = 2.0,
) -> None:
    """Run ``fn(*args)`` for each ``args`` of ``tasks`` on ``workers`` processes.

    Args:
        fn: a module-level function (it is pickled to the workers).
        tasks: argument tuples; task *i* is the *i*-th tuple.
        workers: processes, >= 1 (never more than there are tasks).
        on_result: ``on_result(i, result)`` in the driver, in completion order.
        on_message: gets every item a task sends with :func:`report`.
        initializer, initargs: run once in each worker before its first task.
        preload: modules the fork server imports once (workers inherit them).
        env: environment variables for the pool's processes (set in the driver while it runs).
        poll: seconds between checks for dead workers.
        grace: seconds a terminated worker gets before SIGKILL.
    Raises:
        the first exception of a task (the rest are cancelled), ``KeyboardInterrupt`` /
        :class:`Interrupted` (after stopping the workers), or ``RuntimeError`` when a worker dies.
    """
    todo = list(tasks)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if not todo:
        return
    with _environment(dict(env or {})):
        ctx = _context(preload)
        task_q, out_q = ctx.Queue(), ctx.Queue()
        watch_r, watch_w = ctx.Pipe(duplex=False)  # watch_w stays in this process only
        procs = []
        finished = False
        try:
            for _ in range(min(workers, len(todo))):
                p = ctx.Process(target=_worker_main, args=(fn, task_q, out_q, watch_r, initializer, initargs),
                                name="omnifit-worker", daemon=True)
                procs.append(p)
                p.start()
            with deferred_signals():  # a stop request inside put() would leave the queue's lock held (close() hangs)
                for i, args in enumerate(todo):
                    task_q.put((i, tuple(args)))
                for _ in procs:
                    task_q.put(None)
            remaining = set(range(len(todo)))
            while remaining:
                try:
                    kind, index, payload = out_q.get(timeout=poll)
                except queue_mod.Empty:
                    dead = [p for p in procs if p.exitcode is not None and p.exitcode != 0]
                    if dead:
                        raise RuntimeError(f"a worker process died (exit code {dead[0].exitcode}) with "
                                           f"{len(remaining)} task(s) unfinished") from None
                    if all(p.exitcode is not None for p in procs) and out_q.empty():
                        raise RuntimeError(f"the workers exited with {len(remaining)} task(s) unfinished") from None
                    continue
                if kind == "msg":
                    if on_message is not None:
                        on_message(payload)
                elif kind == "err":
                    exc, tb = payload
                    raise exc from _RemoteTraceback(tb)
                else:
                    remaining.discard(index)
                    on_result(index, payload)
            for p in procs:
                p.join(30.0)
            finished = True
        finally:
            _stop(procs, grace)
            if not finished and ctx.get_start_method() == "forkserver":
                _stop_fork_server()
            task_q.cancel_join_thread()  # queued tasks of a stopped pool are dropped, not flushed
            for q in (task_q, out_q):
                q.close()
            watch_w.close()
            watch_r.close()


def _check_address(address: str) -> None:
    """A ``HOST:PORT`` (or ``ray://HOST:PORT``) address must accept a connection within 5 s: fail at once with
    one line instead of Ray's long reconnect loop. ``"auto"`` is left to Ray."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if address != "auto" and host and port.isdigit():
        try:
            socket.create_connection((host, int(port)), timeout=5).close()
        except OSError as e:
            raise ValueError(f"--address {address}: no Ray cluster reachable ({e}); start one with "
                             "`ray start --head` or leave --address out to run a local Ray instance") from None


def run_ray(
    fn: Callable[..., Any],
    tasks: Iterable[tuple],
    workers: int,
    on_result: Callable[[int, Any], None],
    *,
    address: str | None = None,
    env: Mapping[str, str] | None = None,
    max_retries: int = 2,
    poll: float = 1.0,
) -> None:
    """Run ``fn(*args)`` for each ``args`` of ``tasks`` as Ray tasks of one CPU each.

    Args:
        fn: a module-level function (Ray pickles it by reference).
        tasks: argument tuples; task *i* is the *i*-th tuple.
        workers: CPUs of the local Ray instance started when ``address`` is None (at least 1).
        on_result: ``on_result(i, result)`` in the driver, in completion order.
        address: a Ray cluster to join: ``"auto"``, ``HOST:PORT`` or ``ray://HOST:PORT`` (checked to be reachable
            first). None starts a local instance. A Ray already initialised in this process is used as it is
            and left running; one started here is shut down at the end.
        env: environment variables of the tasks' processes (Ray's ``runtime_env``), e.g. :data:`SINGLE_THREAD_ENV`.
        max_retries: times Ray reruns a task whose worker died.
        poll: seconds between checks, so that a signal in the driver is handled within this long.
    Raises:
        ValueError (one line) when Ray is not installed or the cluster is not reachable; the first exception of
        a task, ``KeyboardInterrupt`` or :class:`Interrupted`: the queued and running tasks are cancelled first.
    """
    todo = list(tasks)
    try:
        import ray
    except ImportError:
        raise ValueError("the Ray executor needs the 'ray' extra: pip install 'omnifit[ray]'") from None
    started = False
    if not ray.is_initialized():
        runtime_env = {"env_vars": dict(env or {})}
        if address:
            _check_address(address)
            try:
                ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
            except ConnectionError as e:
                raise ValueError(f"--address {address}: no Ray cluster reachable ({e}); start one with `ray start --head` "
                                 "or leave --address out to run a local Ray instance") from None
        else:
            ray.init(num_cpus=max(1, workers), runtime_env=runtime_env, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=max_retries)(fn)
        refs = {remote.remote(*args): i for i, args in enumerate(todo)}
        try:
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1, timeout=poll)
                for r in done:
                    result = ray.get(r)
                    on_result(refs.pop(r), result)
        except BaseException:  # Ctrl-C, SIGTERM or a failed task: the queued and running tasks go too
            for r in refs:
                with contextlib.suppress(Exception):
                    ray.cancel(r, force=True)
            raise
    finally:
        if started:
            ray.shutdown()
