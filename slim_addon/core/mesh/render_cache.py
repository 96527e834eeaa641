"""Render meshes by content: each model's render mesh is made once per process.

    cache = RenderMeshCache()
    mesh, reused = cache.build(model, resolution, make)   # make(model, resolution, progress) -> RenderMesh

A render resolution tried before, the same model imported again, Update
Render Geometry run again: each asks for a render mesh that was already
made (a duplicate needs none: it copies its source's current render rows).
The mesh depends only on the model's arrays and the resolution
(build_render_mesh is deterministic: its only random choices come from a
fixed seed), so it is looked up by a digest of exactly those. RenderMesh arrays are read-only, so one mesh can be handed
to every caller.

Entries are dropped least recently used first beyond `max_bytes` (the
arrays' sizes). Safe to call from the UI's worker thread and the main
thread at once: only the table is locked, never a build, so two threads
asking for the same new mesh may both make it (the result is the same).
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections import OrderedDict
from dataclasses import replace

import numpy as np

MAX_BYTES = 256 * 2**20  # a few hundred render meshes of ordinary models; a large one's ~1 MB per 10K vertices

__all__ = ["MAX_BYTES", "RenderMeshCache", "model_digest"]


def model_digest(model) -> str:
    """A digest of everything a render mesh is made from: the node arrays,
    the node colours and whether the model is oriented (not its metadata)."""
    digest = hashlib.blake2b(digest_size=20)
    arrays = (model.centers, model.radii, model.degrees, model.coeffs, model.parents, model.errors)
    for array in arrays + ((model.colors,) if model.colors is not None else ()):
        array = np.ascontiguousarray(array)
        digest.update(f"{array.dtype.str}{array.shape}".encode())
        digest.update(memoryview(array).cast("B"))
    digest.update(b"oriented" if model.oriented else b"unoriented")
    digest.update(b"colors" if model.colors is not None else b"no colors")
    return digest.hexdigest()


def _mesh_bytes(mesh) -> int:
    arrays = (mesh.vertices, mesh.faces, mesh.normals, mesh.colors)
    return int(sum(a.nbytes for a in arrays if a is not None))


class RenderMeshCache:
    def __init__(self, max_bytes: int = MAX_BYTES):
        self.max_bytes = int(max_bytes)
        self._entries: OrderedDict[tuple, object] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    @property
    def nbytes(self) -> int:
        return self._bytes

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
            self._bytes = 0

    def build(self, model, resolution: float, make, progress=None):
        """(mesh, reused): the cached render mesh of `model` at `resolution`,
        or `make(model, resolution, progress)`'s, kept for the next caller. A
        reused mesh's `seconds` is the lookup's time and its stats say
        `reused` (with the `generated_seconds` it once took). Errors and
        cancellation from `make` propagate; nothing is kept then."""
        start = time.perf_counter()
        key = (model_digest(model), float(resolution))
        with self._lock:
            mesh = self._entries.get(key)
            if mesh is not None:
                self._entries.move_to_end(key)
        if mesh is not None:
            stats = {**mesh.stats, "reused": True, "generated_seconds": float(mesh.seconds)}
            return replace(mesh, seconds=time.perf_counter() - start, stats=stats), True
        mesh = make(model, resolution, progress)
        self._keep(key, mesh)
        return mesh, False

    def _keep(self, key, mesh) -> None:
        size = _mesh_bytes(mesh)
        if size > self.max_bytes:
            return
        with self._lock:
            old = self._entries.pop(key, None)
            if old is not None:
                self._bytes -= _mesh_bytes(old)
            self._entries[key] = mesh
            self._bytes += size
            while self._bytes > self.max_bytes:
                _, dropped = self._entries.popitem(last=False)
                self._bytes -= _mesh_bytes(dropped)
