"""Tile tasks on a Dask distributed cluster (`fit --cluster ADDRESS`).

    ClusterRunner(address) -> a runner with imap(fn, tasks) -> (index, result)

Dask (dask.distributed) rather than Ray: its scheduler is one pip-installable
pure-Python package with wheels for every platform this CLI runs on, it
starts on Kubernetes (dask-kubernetes), SLURM / PBS (dask-jobqueue) or plain
workstations (`dask scheduler` + `dask worker ADDRESS`) without a cluster
runtime of its own, and its tasks are ordinary functions on numpy arrays,
which is all a tile is.  See docs/SCALING.md.

It lives with the CLI, the only caller (`--cluster` hands the runner to
core/fit/parallel.fit_scaled), so the Blender extension neither ships nor
imports it, and `distributed` is imported only when a runner is made.  The running slim_addon package is zipped and uploaded to the
workers once per runner, so workers need Python, numpy and distributed, not
this project.  Tasks go out at most IN_FLIGHT_PER_WORKER per worker thread,
so the client holds only that many tiles' points at a time; results are
placed by tile index, so the merged model equals a local fit's."""

from __future__ import annotations

import os
import tempfile
import zipfile

from ..core.errors import SlimError, SlimInputError

IN_FLIGHT_PER_WORKER = 2  # tiles queued per worker thread: keeps workers busy, bounds the client's memory
CONNECT_TIMEOUT = 30  # seconds to reach the scheduler before a clear error


def _client(address: str):
    try:
        from distributed import Client
    except ImportError:
        raise SlimInputError("--cluster needs Dask distributed: pip install -r requirements-cluster.txt "
                             "(or the project's [cluster] extra)") from None
    try:
        return Client(address, timeout=CONNECT_TIMEOUT, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SlimInputError(f"cannot reach the Dask scheduler at {address!r}: {exc}") from None


def package_zip(folder: str) -> str:
    """The slim_addon package (Python files only) zipped into `folder`."""
    package_dir = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # slim_addon/
    root, package = os.path.dirname(package_dir), os.path.basename(package_dir)
    path = os.path.join(folder, f"{package}_tasks.zip")
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for base, dirs, files in os.walk(os.path.join(root, package)):
            dirs[:] = sorted(d for d in dirs if d != "__pycache__")
            for name in sorted(files):
                if name.endswith(".py"):
                    full = os.path.join(base, name)
                    zf.write(full, os.path.relpath(full, root))
    return path


class ClusterRunner:
    kind = "dask"

    def __init__(self, address: str, upload: bool = True):
        self.address = address
        self.client = _client(address)
        threads = self.client.nthreads()
        if not threads:
            self.client.close()
            raise SlimInputError(f"the Dask scheduler at {address!r} has no workers")
        self.workers = int(sum(threads.values()))
        self.reason = None
        if upload and __name__ == "slim_addon.cli.cluster":
            with tempfile.TemporaryDirectory() as tmp:
                self.client.upload_file(package_zip(tmp), load=False)

    def imap(self, fn, tasks):
        from distributed import as_completed

        it = iter(enumerate(tasks))
        index = {}
        queue = as_completed([], with_results=False, loop=self.client.loop)
        limit = IN_FLIGHT_PER_WORKER * self.workers
        exhausted = False

        def top_up():
            nonlocal exhausted
            while not exhausted and len(index) < limit:
                try:
                    i, task = next(it)
                except StopIteration:
                    exhausted = True
                    return
                fut = self.client.submit(fn, task, pure=False, key=f"slim-tile-{id(self)}-{i}")
                index[fut.key] = i
                queue.add(fut)

        try:
            top_up()
            for fut in queue:
                i = index.pop(fut.key)
                try:
                    result = fut.result()
                except (OSError, TimeoutError) as exc:
                    raise SlimError(f"tile {i} failed on the cluster: {exc}") from None
                fut.release()
                top_up()
                yield i, result
        finally:
            for fut in list(queue.futures):  # a cancelled fit: drop what is queued
                fut.cancel()

    def close(self):
        if self.client is not None:
            self.client.close()
            self.client = None
