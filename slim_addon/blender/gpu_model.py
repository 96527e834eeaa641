"""A model on the GPU (gpu_renderer.py): its node texture, and the index
textures of the drawn sets it was rendered with.

`upload_model` packs and uploads the node texture once per model version;
`drawn_set` returns the index texture of a set of node ids (an LOD cut),
rebuilt only when the set changes. A model keeps INDEX_CACHE_SIZE of them,
most recent first, so two 3D views of one mesh with different cuts do not
rebuild theirs on alternate draws. Each drawn set has a serial number, the
frame cache's cheap name for it.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np

from ..core.errors import SlimInputError
from ..core.model import SlimModel
from ..gpu.node_textures import IndexTexture, NodeTexture, pack_index, pack_nodes
from .gpu_targets import float_texture

# Index textures kept per model: one per drawn set in use (an LOD cut per
# 3D view), so two views of one mesh do not rebuild theirs on alternate draws.
INDEX_CACHE_SIZE = 4

_serials = itertools.count(1)


@dataclass
class DrawnSet:
    given: np.ndarray  # the node_ids as passed (a copy)
    packed: IndexTexture
    texture: object
    median_radius: float
    max_degree: int
    serial: int


@dataclass
class GpuModel:
    """A model's node texture on the GPU (returned by SlimGpuRenderer.model)."""

    owner: object
    version: object
    packing: NodeTexture
    texture: object  # gpu.types.GPUTexture
    node_count: int
    oriented: bool
    leaf_ids: np.ndarray
    radii: np.ndarray
    degrees: np.ndarray
    indexes: list = field(default_factory=list)  # DrawnSet, most recent first

    @property
    def max_degree(self) -> int:
        return self.packing.max_degree


def upload_model(owner, version, slim: SlimModel, validated: bool = False) -> GpuModel:
    """Validate (unless the caller just did), pack and upload `slim` (NaN or
    bad degrees would become garbage pixels)."""
    if not validated:
        slim.validate()
    packing = pack_nodes(slim)
    texture = float_texture(packing.data, "RGBA32F")
    return GpuModel(owner, version, packing, texture, slim.node_count, slim.oriented, slim.leaf_indices(),
                    slim.radii.copy(), np.asarray(slim.degrees, dtype=np.int8).copy())


def drawn_set(gm: GpuModel, node_ids) -> DrawnSet:
    """The index texture of the drawn set, rebuilt only when it changes.
    node_ids as for core.raycast.render: indices (duplicates dropped) or
    a boolean mask; None = the leaves."""
    given = gm.leaf_ids if node_ids is None else np.asarray(node_ids)
    for i, entry in enumerate(gm.indexes):
        if given is entry.given or (given.shape == entry.given.shape and given.dtype == entry.given.dtype
                                    and np.array_equal(given, entry.given)):
            gm.indexes.insert(0, gm.indexes.pop(i))
            return entry
    ids = given
    if node_ids is not None:
        if ids.dtype == bool:
            if ids.shape != (gm.node_count,):
                raise SlimInputError(f"node_ids mask has shape {ids.shape} for {gm.node_count} nodes")
            ids = np.flatnonzero(ids)
        elif ids.ndim == 1 and ids.size and np.issubdtype(ids.dtype, np.integer):
            ids = np.unique(ids)
    packed = pack_index(ids, gm.node_count)
    texture = float_texture(packed.data[..., None], "R32F") if packed.count else None
    median = float(np.median(gm.radii[ids])) if packed.count else 0.0
    degree = int(gm.degrees[ids].max()) if packed.count else 1
    entry = DrawnSet(given.copy(), packed, texture, median, degree, next(_serials))
    gm.indexes.insert(0, entry)
    del gm.indexes[INDEX_CACHE_SIZE:]
    return entry
