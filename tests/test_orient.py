"""Consistent node signs for unoriented models (core/mesh/orient.py)."""

from __future__ import annotations

import numpy as np
import pytest

from slim_verify import shapes
from slim_addon.core.errors import SlimInputError
from slim_addon.core.model import SlimModel
from slim_addon.core.mesh.orient import connected_labels, orient_model


def scrambled(model: SlimModel, seed: int = 1, flips=None) -> SlimModel:
    if flips is None:
        flips = np.random.default_rng(seed).choice([-1.0, 1.0], model.node_count)
    out = model.copy()
    out.coeffs = out.coeffs * np.asarray(flips)[:, None]
    out.oriented = False
    return out


def strip(twist: float, around: int = 48, widths=(-0.2, 0.0, 0.2), radius: float = 0.3) -> SlimModel:
    """Plane nodes along a band around the z axis whose cross-section turns
    by `twist` half-turns per loop: 0.5 is a Moebius strip (one-sided)."""
    th = np.repeat(2 * np.pi * np.arange(around) / around, len(widths))
    s = np.tile(widths, around)
    radial = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], 1)
    up = np.array([0.0, 0.0, 1.0])
    across = np.cos(twist * th)[:, None] * radial + np.sin(twist * th)[:, None] * up
    normal = np.cos(twist * th)[:, None] * up - np.sin(twist * th)[:, None] * radial
    coeffs = np.zeros((len(th), 20))
    coeffs[:, 1:4] = normal
    return SlimModel(radial + s[:, None] * across, np.full(len(th), radius), np.ones(len(th), np.int8),
                     coeffs, oriented=False).validate()


@pytest.mark.parametrize("build", [lambda: shapes.sphere(n_nodes=320), lambda: shapes.torus(n_nodes=800, levels=1)],
                         ids=["sphere", "torus"])
def test_random_sign_flips_are_undone_exactly(build):
    model = build()
    fixed = orient_model(scrambled(model))
    assert fixed.oriented
    assert np.allclose(fixed.coeffs, model.coeffs)  # every node back to its outward sign
    info = fixed.metadata["orientation"]
    assert info["components"] == 1 and info["conflict_share"] == 0.0 and info["flipped_nodes"] > 0


def test_all_inward_nodes_are_turned_outward():
    model = shapes.sphere(n_nodes=320)
    fixed = orient_model(scrambled(model, flips=-np.ones(model.node_count)))
    assert np.allclose(fixed.coeffs, model.coeffs)


def test_open_patches_come_out_consistent_within_each_patch():
    shape = shapes.PlanePatches()
    model = shapes.plane_patches(cells=8)
    fixed = orient_model(scrambled(model, seed=3))
    same = np.sign(np.einsum("ij,ij->i", fixed.coeffs[:, 1:4], model.coeffs[:, 1:4]))  # +1 kept, -1 turned
    # Each node belongs to the patch (rectangle o + s e1 + t e2) holding its centre.
    rel = model.centers[:, None, :] - shape.o[None]
    st = np.stack([np.einsum("npj,pj->np", rel, e) / np.einsum("pj,pj->p", e, e) for e in (shape.e1, shape.e2)], -1)
    nearest = shape.o[None] + np.clip(st[..., :1], 0, 1) * shape.e1[None] + np.clip(st[..., 1:], 0, 1) * shape.e2[None]
    patch = np.argmin(np.linalg.norm(model.centers[:, None, :] - nearest, axis=-1), axis=1)
    for p in range(len(shape.o)):
        assert len(np.unique(same[patch == p])) == 1


def test_orientable_twisted_band_is_oriented_and_moebius_strip_is_refused():
    band = orient_model(strip(twist=1.0))
    normal = band.coeffs[:, 1:4]
    ring_order = normal.reshape(48, 3, 3)
    # Neighbouring nodes along the band agree once oriented.
    dots = np.einsum("kwj,kwj->kw", ring_order, np.roll(ring_order, -1, axis=0))
    assert dots.min() > 0.9
    with pytest.raises(SlimInputError, match="cannot orient"):
        orient_model(strip(twist=0.5))


def test_oriented_models_are_returned_unchanged_and_empty_ones_refused():
    model = shapes.sphere(n_nodes=80, levels=1)
    same = orient_model(model)
    assert same is not model and np.array_equal(same.coeffs, model.coeffs)
    empty = SlimModel(np.zeros((0, 3)), np.zeros(0), np.zeros(0, np.int8), np.zeros((0, 20)), oriented=False)
    with pytest.raises(SlimInputError, match="no nodes"):
        orient_model(empty)


def test_connected_labels():
    labels = connected_labels(7, np.array([0, 1, 4, 6]), np.array([1, 2, 5, 4]))
    assert labels.tolist() == [0, 0, 0, 3, 4, 4, 4]
