"""Issue 8, polygonizer: thin sheets, near-touching parts and singular
points on lattice corners (slim_verify/stability), vertices against the true
surface, topology checked."""

import pytest

from slim_verify import stability

ENV = stability.Env()


@pytest.mark.parametrize("case", stability.cases(["polygonize"]), ids=lambda c: c.name)
def test_case_meets_its_bound(case):
    result = stability.run_case(case, ENV)
    if case.open_finding:  # a known miss (docs/STABILITY.md): it must still miss, and only that way
        assert result.status == "open", f"{case.name}: {result.failures}"
        return
    assert result.passed, f"{case.name}: {result.failures} ({result.measurement})"


def test_near_touching_parts_are_open_below_a_cell_and_separate_above():
    touching = [c for c in stability.cases(["polygonize"]) if "near-touching" in c.name]
    assert [bool(c.open_finding) for c in touching] == [True, False]
    assert all(any(k.name == "components" and k.limit == 2 for k in c.bound.checks) for c in touching)


def test_the_saddle_really_sits_on_a_lattice_point():
    # The anchor node pins the lattice origin (bounds - 2 h) to a multiple of h.
    import numpy as np

    from slim_addon.core.mesh.lattice import Lattice
    from slim_addon.core.mesh.field import SlimField

    anchor = stability._anchor_node(-2.25)
    plane, _ = stability.grid_plane_model(cells=2)
    fld = SlimField(stability._concatenate(plane, anchor))
    lattice = Lattice(fld, 0.0625, 10 ** 6)
    ijk = (np.zeros(3) - lattice.origin) / lattice.h
    assert np.array_equal(ijk, np.round(ijk))
