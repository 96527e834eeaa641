"""Issue 8, fitter: hostile scans (coplanar, collinear, duplicated, 5
points, noise, uneven density, far outliers, missing and flipped normals)
fitted, then the RENDERED surface measured against the true shape
(slim_verify/stability): within a few tolerances, no holes in a closed
surface, supports not inflated by outliers, no NaN, or a clean error."""

import pytest

from slim_verify import stability

ENV = stability.Env()


@pytest.mark.parametrize("case", stability.cases(["fit"]), ids=lambda c: c.name)
def test_case_meets_its_bound(case):
    result = stability.run_case(case, ENV)
    if case.open_finding:  # a known miss (docs/STABILITY.md): it must still miss, and only that way
        assert result.status == "open", f"{case.name}: {result.failures}"
        return
    assert result.passed, f"{case.name}: {result.failures} ({result.measurement})"
