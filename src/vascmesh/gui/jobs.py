"""Background jobs of the GUI: meshing and whole-network fits run in a separate process.

A mesh of a whole-brain network takes tens of seconds of CPU; run in the server's own
process it would hold the interpreter (and the event loop that answers the browser) for
that long.  One persistent worker process (started with ``spawn``, so it inherits no
VTK context or thread from the server) takes jobs in order and reports progress on a
queue; the application polls the queue from its event loop.  Cancelling a job ends the
worker and starts a fresh one.

The worker imports only :mod:`vascmesh.gui.engine` (no trame, no VTK rendering) and runs
its small-matrix BLAS calls on one thread (the server and the browser share the cores).
"""

from __future__ import annotations

import itertools
import multiprocessing
import os
import queue
import time
from dataclasses import dataclass

#: fractions closer than this to the last reported one are not sent (a queue message each)
_PROGRESS_STEP = 0.01


@dataclass
class Event:
    """Something a job reported.

    Attributes
    ----------
    job : the job id (from :meth:`Worker.submit`).
    kind : ``"progress"``, ``"done"`` or ``"error"``.
    stage, fraction : for progress events.
    result : the job's return value (``"done"``); message : the error text (``"error"``).
    """

    job: int
    kind: str
    stage: str = ""
    fraction: float = 0.0
    result: object = None
    message: str = ""


def _run(kind: str, payload: dict, progress):
    from vascmesh.gui import engine

    if kind == "mesh":
        return {"result": engine.mesh(payload["model"], payload["params"], progress=progress)}
    if kind == "fit":
        progress("fitting the model", 0.0)
        return {"model": engine.model_for(**payload)}
    if kind == "sleep":  # for tests of the machinery
        time.sleep(float(payload.get("seconds", 1.0)))
        return {"slept": payload.get("seconds", 1.0)}
    raise ValueError(f"unknown job kind {kind!r}")


def _serve(tasks, events, parent: int | None = None) -> None:
    """The worker's loop: run each (job, kind, payload) task, report progress, result or error.

    It ends when told (a None task) or when its server process ``parent`` is gone (killed:
    nobody would read its results, and a worker left behind holds its memory)."""
    from threadpoolctl import threadpool_limits

    from vascmesh.errors import VascmeshError

    threadpool_limits(1)
    while True:
        try:
            task = tasks.get(timeout=1.0)
        except queue.Empty:
            if parent is not None and os.getppid() != parent:
                return
            continue
        if task is None:
            return
        job, kind, payload = task
        last = {"stage": None, "fraction": -1.0}

        def progress(stage, fraction, job=job, last=last):
            fraction = float(fraction)
            if stage != last["stage"] or abs(fraction - last["fraction"]) >= _PROGRESS_STEP or fraction >= 1.0:
                last["stage"], last["fraction"] = stage, fraction
                events.put(Event(job, "progress", stage=str(stage), fraction=fraction))

        try:
            events.put(Event(job, "done", result=_run(kind, payload, progress)))
        except VascmeshError as exc:
            events.put(Event(job, "error", message=str(exc)))
        except Exception as exc:  # noqa: BLE001 - a worker must report, not die, on any failure
            events.put(Event(job, "error", message=f"{type(exc).__name__}: {exc}"))


class Worker:
    """One background process running jobs in order.

    Examples
    --------
    >>> worker = Worker()                                  # doctest: +SKIP
    >>> job = worker.submit("mesh", {"model": model, "params": engine.MeshParams()})  # doctest: +SKIP
    >>> for event in worker.poll(): ...                    # doctest: +SKIP
    """

    def __init__(self):
        self._context = multiprocessing.get_context("spawn")
        self._ids = itertools.count(1)
        self.running: dict[int, str] = {}
        self._start()

    def _start(self) -> None:
        self._tasks = self._context.Queue()
        self._events = self._context.Queue()
        self._process = self._context.Process(target=_serve, args=(self._tasks, self._events, os.getpid()), daemon=True,
                                              name="vascmesh-gui-worker")
        self._process.start()

    @property
    def alive(self) -> bool:
        return self._process.is_alive()

    def submit(self, kind: str, payload: dict) -> int:
        """Queue a job (``"mesh"``, ``"fit"``); returns its id."""
        if not self._process.is_alive():
            self._start()
        job = next(self._ids)
        self.running[job] = kind
        self._tasks.put((job, kind, payload))
        return job

    def poll(self, limit: int = 1000) -> list[Event]:
        """The events reported since the last poll (never blocks)."""
        out = []
        for _ in range(limit):
            try:
                event = self._events.get_nowait()
            except queue.Empty:
                break
            if event.kind in ("done", "error"):
                self.running.pop(event.job, None)
            out.append(event)
        if not out and self.running and not self._process.is_alive():
            for job in list(self.running):
                out.append(Event(job, "error", message="the background worker stopped unexpectedly"))
            self.running.clear()
        return out

    def cancel(self) -> list[int]:
        """Stop every queued and running job (the worker restarts); returns their ids."""
        jobs = list(self.running)
        self.running.clear()
        self._process.terminate()
        self._process.join(timeout=5)
        self._start()
        return jobs

    def close(self) -> None:
        """End the worker process."""
        try:
            self._tasks.put(None)
            self._process.join(timeout=2)
        finally:
            if self._process.is_alive():
                self._process.terminate()


__all__ = ["Worker", "Event"]
