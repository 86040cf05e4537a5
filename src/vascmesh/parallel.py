"""Parts of a mesh built in worker processes, with results identical to a serial build.

Every furcation block and every vessel sweep is a pure function of its inputs
(:mod:`vascmesh.mesh.parts`), so they can be built in any order and in any process.
:func:`map_parts` maps such a function over a list of items in a pool of forked worker
processes and returns the results in the items' order: the same objects, bit for bit,
as ``[function(item) for item in items]``.

Why forked processes, not threads or a spawned pool: the parts are numpy code on small
arrays, which holds the GIL most of the time (threads would run one at a time); a
forked child starts in milliseconds and already holds the model, the template and the
blocks built so far (copy-on-write), so only the items' indices go to the workers and
only the parts come back (pickled: 0.3 s for the 400 MB of BraVa P1's vessel parts).

BLAS threads: each worker runs with one BLAS thread (threadpoolctl), so ``N`` workers
use ``N`` cores, not ``N x cores`` threads fighting over them; :func:`blas_threads`
bounds the calling process the same way (:mod:`vascmesh.pipeline` wraps its fit and
mesh stages in it: the small matrix products of the fit ran 6-10x slower in CPU time
with OpenBLAS's default pool on a loaded 2-core machine, issue 11).

>>> from vascmesh.parallel import map_parts
>>> map_parts(abs, [-1, 2, -3], workers=2)
[1, 2, 3]
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed

from vascmesh.errors import VascmeshError

#: fewer items than this are built in the calling process (a pool costs more than it saves)
MIN_PARALLEL_ITEMS = 8

# The job of the pool being run: (function, items). Set just before the pool forks its
# workers, which inherit it; reset when the pool is done. Not a cache: it holds one
# job's arguments for the duration of :func:`map_parts` only.
_JOB: tuple | None = None
# the thread-pool limit a worker holds for its whole life
_WORKER_LIMITS = None


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity; ``os.process_cpu_count()``
    on Python >= 3.13)."""
    count = getattr(os, "process_cpu_count", None)
    if count is not None:
        return max(1, int(count() or 1))
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def resolve_workers(workers: int | None) -> int:
    """The number of worker processes for ``workers``: None or 0 means every available
    core, a negative number that many fewer than every core (at least 1).

    Raises
    ------
    VascmeshError : ``workers`` is not an integer.
    """
    if workers is None:
        return available_cores()
    if isinstance(workers, bool) or not isinstance(workers, int):
        try:
            as_int = int(workers)
        except (TypeError, ValueError):
            raise VascmeshError(f"workers must be an integer, got {workers!r}") from None
        if as_int != workers:
            raise VascmeshError(f"workers must be an integer, got {workers!r}")
        workers = as_int
    if workers == 0:
        return available_cores()
    if workers < 0:
        return max(1, available_cores() + workers)
    return workers


@contextlib.contextmanager
def blas_threads(limit: int = 1):
    """Bound the BLAS / OpenMP thread pools of this process to ``limit`` threads inside the
    ``with`` block (threadpoolctl); a no-op when threadpoolctl finds no pool."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=limit):
        yield


def _start_worker() -> None:
    import warnings

    from threadpoolctl import threadpool_limits

    global _WORKER_LIMITS
    _WORKER_LIMITS = threadpool_limits(limits=1)
    # A forked worker must not write to stderr: the parent may hold its lock at the fork
    # (the CLI's progress bar draws from a thread), and the worker would wait on it
    # forever. The parts report through their results; numpy's floating-point warnings
    # (degenerate cells, already flagged by their quality) are the only other output.
    warnings.simplefilter("ignore", RuntimeWarning)


def _run(index: int):
    function, items = _JOB
    return function(items[index])


def _fork_context():
    try:
        return multiprocessing.get_context("fork")
    except ValueError:  # no fork on this platform (Windows)
        return None


def map_parts(function, items, workers: int | None = 1, order=None, on_result=None) -> list:
    """``[function(item) for item in items]``, computed by ``workers`` forked processes.

    Parameters
    ----------
    function : a pure function of one item (any callable: it is not pickled, the workers
        inherit it).
    items : a sequence of items (not pickled either).
    workers : worker processes (see :func:`resolve_workers`; 1: in this process, the
        default). Fewer than :data:`MIN_PARALLEL_ITEMS` items, a platform without fork, or a
        call from inside a worker are computed here.
    order : optional sequence of item indices giving the order in which items are handed
        to the workers (e.g. the most costly first, so that no worker is left with a long
        item at the end); the results are in the items' order whatever it is.
    on_result : optional ``on_result(done, total)`` called in this process as results arrive.

    Returns
    -------
    list of the results, in the items' order; each result is pickled by its worker and
    unpickled here (the values are those a serial call returns, bit for bit).

    Raises
    ------
    Whatever ``function`` raised for the first failing item in the items' order (after
    the other items are done, as a serial map would, so the error does not depend on
    the number of workers).
    """
    global _JOB
    items = list(items)
    n = len(items)
    report = on_result or (lambda done, total: None)
    n_workers = min(resolve_workers(workers), n)
    context = _fork_context()
    if n_workers <= 1 or n < MIN_PARALLEL_ITEMS or context is None or _JOB is not None \
            or multiprocessing.current_process().daemon:
        out = []
        for k, item in enumerate(items):
            out.append(function(item))
            report(k + 1, n)
        return out
    sequence = list(range(n)) if order is None else [int(i) for i in order]
    if sorted(sequence) != list(range(n)):
        raise VascmeshError("map_parts: order must be a permutation of the item indices")
    _JOB = (function, items)
    try:
        with ProcessPoolExecutor(max_workers=n_workers, mp_context=context, initializer=_start_worker) as pool:
            futures = {pool.submit(_run, i): i for i in sequence}
            results = [None] * n
            errors = {}
            for done, future in enumerate(as_completed(futures), start=1):
                i = futures[future]
                error = future.exception()
                if error is None:
                    results[i] = future.result()
                else:
                    errors[i] = error
                report(done, n)
    finally:
        _JOB = None
    if errors:  # the error a serial map would have raised: the first failing item's
        raise errors[min(errors)]
    return results


def build_furcations(furcations, template, density: float, workers: int | None = 1, fids=None,
                     progress=None) -> list:
    """The block of each furcation (:func:`vascmesh.mesh.parts.build_furcation`), in order.

    Parameters
    ----------
    furcations : the FurcationModels to build.
    template, density : the O-grid and the longitudinal density.
    workers : worker processes (:func:`resolve_workers`).
    fids : the furcation ids (default ``0 .. len(furcations) - 1``).
    progress : optional ``progress(done, total)``.

    Returns
    -------
    list of FurcationPart, one per furcation, identical to a serial build.
    """
    from vascmesh.mesh.parts import build_furcation

    furcations = list(furcations)
    ids = list(range(len(furcations))) if fids is None else [int(f) for f in fids]
    # the largest blocks first (more daughters, longer tubes in radii), so no worker is
    # left with a long block at the end
    cost = [len(f.tubes) * sum(float(getattr(t, "length_mm", 1.0)) for t in f.tubes)
            / max(float(f.inlet.radius), 1e-9) for f in furcations]
    order = sorted(range(len(furcations)), key=lambda i: -cost[i])

    def build(job):
        part = build_furcation(job[0], job[1], template, density)
        # the part's lazily computed checks (its rank: the solver's checks on its faces)
        # are computed here, in the worker, and come back with it, instead of one by one
        # in the calling process when the corrections first look at the part
        part.rank()
        return part

    return map_parts(build, list(zip(ids, furcations)), workers, order=order, on_result=progress)


def sweep_vessels(jobs, template, density: float, workers: int | None = 1, progress=None) -> list:
    """The sweep of each vessel (:func:`vascmesh.mesh.parts.sweep_vessel`), in order.

    Parameters
    ----------
    jobs : (vessel, upstream, downstream) per vessel: the VesselModel, the
        (FurcationPart, daughter index) it leaves or None, the FurcationPart it enters or None.
    template, density : the O-grid and the longitudinal density.
    workers : worker processes (:func:`resolve_workers`).
    progress : optional ``progress(done, total)``.

    Returns
    -------
    list of VesselPart, one per job, identical to a serial sweep.
    """
    from vascmesh.mesh.parts import sweep_vessel

    jobs = list(jobs)
    # the longest vessels first (their sweeps cost in proportion to their sections)
    order = sorted(range(len(jobs)), key=lambda i: -float(getattr(jobs[i][0], "length_mm", 0.0) or 0.0))
    return map_parts(lambda job: sweep_vessel(job[0], template, density, job[1], job[2]), jobs, workers,
                     order=order, on_result=progress)


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process and of its finished worker processes."""
    import resource
    import time

    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + children.ru_utime + children.ru_stime
