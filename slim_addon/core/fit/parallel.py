"""Tile tasks on all the cores of one machine (tiles.fit_tiled's runners).

    make_runner(workers=None) -> a runner with imap(fn, tasks) -> (index, result)

* workers None: every core this process may use; 1: serial, in-process.
* Processes (concurrent.futures.ProcessPoolExecutor, "spawn": no fork of a
  process holding threads or a GPU context) run the top-level task functions
  of tiles.py on pickled arrays.  At most 2 x workers tasks are in flight, so
  only that many tiles' points are held at once.
* Where a spawned interpreter could not import the task functions by name,
  threads run them instead (numpy's kernels release the GIL), and the
  runner says why in `reason`.  That is the case inside Blender: the
  extension lives in Blender's `bl_ext` package, which a plain Python cannot
  import, and Blender's own binary is no Python to spawn.
* The order tasks finish in never changes a result: fit_tiled places each
  tile's result by its index and merges in tile order.
* Closing the generator (a cancelled fit) cancels the queued tasks and ends
  the worker processes at once."""

from __future__ import annotations

import os
import sys
import threading
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, ThreadPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool

from ..errors import SlimError, SlimInputError
from .tiles import SerialRunner

IN_FLIGHT_PER_WORKER = 2  # tasks queued per worker: keeps workers busy, bounds the tiles held in memory


def default_workers() -> int:
    """The cores this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def process_pool_reason() -> str | None:
    """Why worker processes cannot run the tile tasks here (None: they can)."""
    if not __name__.startswith("slim_addon."):
        return f"the add-on is loaded as {__name__.rsplit('.core.', 1)[0]!r}, which a worker process cannot import"
    if "bpy" in sys.modules and os.path.basename(sys.executable or "").lower().startswith("blender"):
        return "inside Blender, whose binary is no Python interpreter for worker processes"
    if not sys.executable:
        return "no Python interpreter to start worker processes with"
    return None


class _PoolRunner:
    kind = "processes"

    def __init__(self, workers: int, executor):
        self.workers = workers
        self.executor = executor
        self.reason = None

    def imap(self, fn, tasks):
        """Yield (index, fn(task)) as tasks finish; tasks are drawn lazily."""
        pending = {}
        it = iter(enumerate(tasks))
        limit = IN_FLIGHT_PER_WORKER * self.workers
        done_all = False
        try:
            while True:
                while not done_all and len(pending) < limit:
                    try:
                        i, task = next(it)
                    except StopIteration:
                        done_all = True
                        break
                    pending[self.executor.submit(fn, task)] = i
                if not pending:
                    return
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in sorted(finished, key=pending.get):
                    i = pending.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool:
                        raise SlimError("a fit worker process ended abruptly (out of memory?); "
                                        "try fewer workers (--workers 1 fits in this process)") from None
                    yield i, result
        except BaseException:
            self._abort(pending)
            raise
        finally:
            if pending:  # the consumer stopped early (GeneratorExit): a cancelled fit
                self._abort(pending)

    def _abort(self, pending):
        for fut in pending:
            fut.cancel()
        pending.clear()
        self.close(kill=True)

    def close(self, kill: bool = False):
        if self.executor is None:
            return
        procs = list(getattr(self.executor, "_processes", {}) or {}) if kill else []
        workers = getattr(self.executor, "_processes", {}) or {}
        self.executor.shutdown(wait=not kill, cancel_futures=True)
        if kill:
            for pid in procs:  # running tasks do not see cancel(): end their processes
                proc = workers.get(pid)
                if proc is not None and proc.is_alive():
                    proc.terminate()
        self.executor = None


class _ThreadRunner(_PoolRunner):
    """Threads share this process: a cancelled fit also stops the tiles in
    progress (their fits' progress callbacks see the cancel event)."""
    kind = "threads"

    def imap(self, fn, tasks):
        stop = threading.Event()

        def check(_fraction, _message):
            return not stop.is_set()

        try:
            yield from super().imap(fn, ({**task, "progress": check} for task in tasks))
        finally:
            stop.set()

    def close(self, kill: bool = False):
        if self.executor is not None:
            self.executor.shutdown(wait=not kill, cancel_futures=True)
            self.executor = None


def make_runner(workers: int | None = None, prefer: str = "processes"):
    """A runner for `workers` (None: default_workers()); prefer="threads"
    skips processes.  Close it when done (`with closing(...)` or close())."""
    if workers is None:
        workers = default_workers()
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise SlimInputError(f"workers must be a whole number >= 1, got {workers!r}")
    if workers == 1:
        return SerialRunner()
    reason = process_pool_reason() if prefer == "processes" else "threads asked for"
    if reason is None:
        import multiprocessing

        runner = _PoolRunner(workers, ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")))
    else:
        runner = _ThreadRunner(workers, ThreadPoolExecutor(workers, thread_name_prefix="slim-tile"))
        runner.reason = reason
    return runner


def fit_scaled(scan, options=None, progress=None, *, workers: int | None = None, tile_points: int | None = None,
               runner=None):
    """fit_tiled on this machine's cores (workers), or on the given runner
    (the CLI's `--cluster` passes a cli/cluster.ClusterRunner, which it
    closes).  A scan of at most tile_points points is one ordinary fit, in
    this process, and starts no worker."""
    from .tiles import TILE_POINTS, fit_tiled

    tile_points = TILE_POINTS if tile_points is None else int(tile_points)
    if tile_points < 1000:
        raise SlimInputError(f"tile points must be >= 1000, got {tile_points}")
    if runner is not None:
        return fit_tiled(scan, options, progress, tile_points=tile_points, runner=runner)
    own = SerialRunner() if len(scan.points) <= tile_points else make_runner(workers)
    try:
        return fit_tiled(scan, options, progress, tile_points=tile_points, runner=own)
    finally:
        own.close()
