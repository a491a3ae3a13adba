"""Host side of the emulated processors: where a task's computation runs on this machine.

A task function may return an `Offload` instead of its output: it has snapshotted its inputs
(on the main thread, at release), `compute()` is the computation and `apply(result)` turns the
result into the output and does its side effects on the main thread. `HostWorker` (a thread)
and `ProcessHost` (a process with its own copy of the MLP state) run such computations one at a
time, in submission order, as one emulated processor would; `HostJob` carries one computation's
result and its host CPU time (garbage collection excluded, `_GcClock`). The scheduler
(`flight/executive/scheduler.py`) decides when a result takes effect in sim time.

A `ProcessHost` request is `(method, args)` on its state: `method` may be a dotted path
("est.slam.run_analysis"), and `SEQ` runs several requests in order as one job (their last
value returned), so a task can prefix its computation with a call on the same state.
"""

from __future__ import annotations

import functools
import gc
import queue
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from interfaces.scenario import freeze_startup_heap

SEQ = "__seq__"  # `Offload.remote` method name: args is a tuple of (method, args) run in order


def _identity(x: Any) -> Any:
    return x


@dataclass
class Offload:
    """What a task function returns to have its computation run on a host worker.

    The function (main thread, at release) has taken its inputs; `compute()` must touch no
    state the main thread reads or changes meanwhile; `apply(result)` runs on the main thread
    when the output takes effect and returns the task output (None: no new output). `remote`
    names the computation for a host in another process, which holds its own copy of the state
    (`compute` is a closure over this process's)."""

    compute: Callable[[], Any]
    apply: Callable[[Any], Any] = _identity
    remote: tuple[str, tuple] | None = None  # (method, args): the same computation on a `ProcessHost`'s state


class HostJob:
    """One offloaded computation: `done()`, then `value`, `ok`, `error`, `cpu_ns` (the worker
    thread's CPU time of the computation, garbage collection excluded) and `gc_ns`."""

    def __init__(self, fn: Callable[[], Any]):
        self.fn = fn
        self.value: Any = None
        self.ok = False
        self.error = ""
        self.cpu_ns = 0
        self.gc_ns = 0
        self._done = threading.Event()

    def done(self) -> bool:
        return self._done.is_set()

    def wait(self, timeout_s: float | None = None) -> bool:
        return self._done.wait(timeout_s)

    def _run(self, cpu_clock_ns: Callable[[], int], gcc: _GcClock | None) -> None:
        g0 = gcc.total_ns() if gcc is not None else 0
        c0 = cpu_clock_ns()
        try:
            self.value, self.ok = self.fn(), True
        except Exception as exc:  # noqa: BLE001 - nothing raises out of a flight task
            self.error = traceback.format_exception_only(type(exc), exc)[-1].strip()
        c1 = cpu_clock_ns()
        self.gc_ns = (gcc.total_ns() - g0) if gcc is not None else 0
        self.cpu_ns = max(0, c1 - c0 - self.gc_ns)
        self._done.set()


class HostWorker:
    """The host thread of an emulated processor: runs submitted computations one at a time,
    in submission order. `submit(offload) -> HostJob`; `close()` ends the thread after its queue.
    With the GIL the thread shares the interpreter with the loop (a long C call holds it)."""

    def __init__(self, name: str = "mlp-host", exclude_gc: bool = True):
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._gc = _gc_clock() if exclude_gc else None
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def submit(self, off: Offload) -> HostJob:
        job = HostJob(off.compute)
        self._q.put(job)
        return job

    def close(self, timeout_s: float = 5.0) -> None:
        self._q.put(None)
        self._thread.join(timeout_s)

    def _loop(self) -> None:
        while True:
            job = self._q.get()
            if job is None:
                return
            job._run(time.thread_time_ns, self._gc)


def _resolve(state: Any, method: str) -> Callable[..., Any]:
    obj = state
    for part in method.split("."):
        obj = getattr(obj, part)
    return obj


def _call(state: Any, why: str, method: str | None, args: tuple) -> Any:
    if state is None:
        raise RuntimeError(f"MLP host state not built: {why}")
    if method is None:  # `ProcessHost.start`'s readiness check
        return True
    if method == SEQ:
        out = None
        for m, a in args:
            out = _resolve(state, m)(*a)
        return out
    return _resolve(state, method)(*args)



def _process_host_main(conn, factory: Callable[..., Any], args: tuple, nice: int = 0) -> None:
    """The host process: builds its state, then runs (method, args) requests in order."""
    import os

    if nice:
        # Below the loop's process for the OS (on two shared cores a keyframe starting on a newly woken
        # host preempted the LLP loop for 150-400 ms): niced, and batch (no wakeup preemption).
        try:
            os.nice(nice)
            os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
        except (AttributeError, OSError):
            pass
    gcc = _GcClock(time.thread_time_ns)
    why = ""
    try:
        state = factory(*args)
    except Exception as exc:  # noqa: BLE001 - every request then fails with this reason
        state, why = None, traceback.format_exception_only(type(exc), exc)[-1].strip()
    freeze_startup_heap()  # the built state and the imports: out of every later full collection
    while True:
        try:
            req = conn.recv()
        except (EOFError, OSError):
            return
        if req is None:
            return
        job = HostJob(functools.partial(_call, state, why, *req))
        job._run(time.thread_time_ns, gcc)
        try:
            conn.send((job.ok, job.value, job.error, job.cpu_ns, job.gc_ns))
        except Exception as exc:  # noqa: BLE001 - an unpicklable result is a failed computation
            conn.send((False, None, f"result not sent: {exc!r}", job.cpu_ns, job.gc_ns))


class ProcessHost:
    """An emulated processor's host in a process of its own (no GIL shared with the loop).

    The process builds its state with `factory(*args)` (picklable; a spawned process, so the
    caller's threads and sockets are not inherited; `start_method="fork"` inherits the imported
    modules instead, safe only before the caller has started threads), started at the first
    `submit` or `start()` (not while the flight process starts and subscribes: in realtime
    nothing waits for it), and runs each
    submitted `Offload.remote` (method, args) on it, in order; results come back by pipe, read
    by a thread here.
    `cpu_ns` is the host process's thread CPU time of the call; `nice` > 0 runs the host below
    the caller for the OS scheduler (niced, SCHED_BATCH), as the MLP must not take the LLP's core."""

    def __init__(self, factory: Callable[..., Any], args: tuple = (), name: str = "mlp-host", nice: int = 0,
                 start_method: str = "spawn"):  # fmt: skip
        self._factory, self._args, self._name, self._nice = factory, args, name, int(nice)
        self._method = start_method
        self._jobs: list[HostJob] = []  # sent, result not back yet (FIFO)
        self._lock = threading.Lock()
        self._out: queue.SimpleQueue = queue.SimpleQueue()
        self._proc = None

    def _start(self) -> None:
        import multiprocessing as mp

        name = self._name
        ctx = mp.get_context(self._method)
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_process_host_main, args=(child, self._factory, self._args, self._nice),
                                 name=name, daemon=True)  # fmt: skip
        self._proc.start()
        child.close()
        self._reader = threading.Thread(target=self._read, name=f"{name}-reader", daemon=True)
        self._reader.start()
        # Sending blocks while the pipe is full (a HazCam cloud is larger than its buffer, and the
        # host may still be starting): a thread sends, so `submit` never blocks the loop.
        self._sender = threading.Thread(target=self._send, name=f"{name}-sender", daemon=True)
        self._sender.start()

    def start(self) -> HostJob:
        """Start the process now (not at the first `submit`); the job completes once its state is
        built (`ok` False, with the reason, if building failed)."""
        return self.submit(Offload(lambda: True, remote=(None, ())))

    def submit(self, off: Offload) -> HostJob:
        if self._proc is None:
            self._start()
        job = HostJob(off.compute)
        self._out.put((job, off.remote))
        return job

    def _send(self) -> None:
        while True:
            item = self._out.get()
            if item is None:
                try:
                    self._conn.send(None)
                except Exception:  # noqa: BLE001 - the host is gone already
                    pass
                return
            job, remote = item
            with self._lock:
                self._jobs.append(job)
            try:
                self._conn.send(remote)
            except Exception as exc:  # noqa: BLE001 - the host is gone: the job fails
                with self._lock:
                    if job in self._jobs:
                        self._jobs.remove(job)
                job.error = f"MLP host process: {exc!r}"
                job._done.set()

    def _read(self) -> None:
        while True:
            try:
                ok, value, error, cpu_ns, gc_ns = self._conn.recv()
            except (EOFError, OSError):
                break
            with self._lock:
                job = self._jobs.pop(0)
            job.ok, job.value, job.error, job.cpu_ns, job.gc_ns = ok, value, error, cpu_ns, gc_ns
            job._done.set()
        with self._lock:
            jobs, self._jobs = self._jobs, []
        for job in jobs:
            job.error = "MLP host process ended"
            job._done.set()

    def close(self, timeout_s: float = 5.0) -> None:
        if self._proc is None:
            return
        self._out.put(None)
        self._sender.join(timeout_s)
        self._proc.join(timeout_s)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(1.0)
        self._conn.close()


class _GcClock:
    """Thread CPU time spent in Python's garbage collector, per thread.

    A collection that happens to start inside a task run is an artefact of emulating the flight
    code in Python (the LLP runs compiled code); the scheduler subtracts it from the run and
    reports it separately instead of charging it."""

    def __init__(self, cpu_clock_ns: Callable[[], int]):
        self._cpu = cpu_clock_ns
        self._local = threading.local()
        gc.callbacks.append(self._cb)

    def _cb(self, phase: str, info: dict) -> None:
        loc = self._local
        if phase == "start":
            loc.t0 = self._cpu()
        elif getattr(loc, "t0", None) is not None:
            loc.total = getattr(loc, "total", 0) + self._cpu() - loc.t0
            loc.t0 = None

    def total_ns(self) -> int:
        return getattr(self._local, "total", 0)


_GC_CLOCK: _GcClock | None = None


def _gc_clock() -> _GcClock:
    """The one collector hook of the process (shared by all schedulers)."""
    global _GC_CLOCK
    if _GC_CLOCK is None:
        _GC_CLOCK = _GcClock(time.thread_time_ns)
    return _GC_CLOCK
