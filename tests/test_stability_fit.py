"""Issue 8, fitter: hostile scans (coplanar, collinear, duplicated, 5
points, noise, uneven density, far outliers, missing and flipped normals)
fitted, then the RENDERED surface measured against the true shape
(core/stability.py): within a few tolerances, no holes in a closed
surface, supports not inflated by outliers, no NaN, or a clean error."""

import pytest

from slim_verify import stability

ENV = stability.Env()

# Open findings (docs/STABILITY.md, "Open findings"): the fitter misses these
# bounds today. strict: the day it meets them, this list must shrink.
OPEN: dict[str, str] = {}


def _param(case):
    if case.name in OPEN:
        return pytest.param(case, marks=pytest.mark.xfail(reason=OPEN[case.name], strict=True))
    return case


@pytest.mark.parametrize("case", [_param(c) for c in stability.cases(["fit"])], ids=lambda c: c.name)
def test_case_meets_its_bound(case):
    result = stability.run_case(case, ENV)
    assert result.passed, f"{case.name}: {result.failures} ({result.measurement})"
