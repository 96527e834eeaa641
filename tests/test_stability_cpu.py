"""Issue 8, reference ray caster: stiff and extreme cases against analytic
truth (slim_verify/stability), each with its measured bound; and the machinery
that judges them (a case that misses its bound must fail)."""

import numpy as np
import pytest

from slim_addon.core.render import raycast
from slim_verify import stability
from slim_addon.core.render.camera import Camera
from slim_addon.core.errors import SlimInputError

ENV = stability.Env()  # scenes and reference renders shared by this module's cases


@pytest.mark.parametrize("case", stability.cases(["cpu"]), ids=lambda c: c.name)
def test_case_meets_its_bound(case):
    result = stability.run_case(case, ENV)
    if case.open_finding:  # a known miss (docs/STABILITY.md): it must still miss, and only that way
        assert result.status == "open", f"{case.name}: {result.failures}"
        return
    assert result.passed, f"{case.name}: {result.failures} ({result.measurement})"


def test_the_double_root_case_bounds_and_reports_the_found_fraction():
    case = next(c for c in stability.cases(["cpu"]) if c.name.startswith("cubic double root"))
    limits = {k.name: (k.op, k.limit) for k in case.bound.checks}
    assert limits["double_found"] == (">=", 0.5) and limits["double_found_real"] == (">=", 0.9)
    result = stability.run_case(case, ENV)
    extra = result.measurement.extra
    # The stored cubics keep a real pair about half the time: more cannot be promised.
    assert 0.45 < extra["real_pair"] < 0.55 and extra["double_found"] >= extra["real_pair"] * extra["double_found_real"]
    other = stability.result_row(result)[9]
    assert "double_found " in other and "double_found_real " in other and "real_pair " in other


def test_the_exact_discriminant_decides_the_stored_cubic():
    from slim_verify.stability.cpu import stored_cubic_discriminant

    # (s - 1)^2 (s + 1) exactly: 0; s^3 - s: three real roots; s^3 + s: one.
    d = stored_cubic_discriminant(np.array([[1.0, -1.0, -1.0, 1.0], [0.0, -1.0, 0.0, 1.0], [0.0, 1.0, 0.0, 1.0]]))
    assert d[0] == 0 and d[1] > 0 > d[2]


def test_every_listed_kind_of_case_is_there():
    names = " | ".join(c.name for c in stability.cases(["cpu"]))
    for words in ("degree 1", "nearly planar", "parallel", "grazing", "tangent", "double root",
                  "three roots", "0.0002 across", "20000 across", "1000 from", "100000 from", "1e+07 from",
                  "radius ratio 1e-6", "overlapping", "weight", "inside support", "near plane",
                  "orthographic clip range"):
        assert words in names, words


def test_a_wrong_picture_fails_the_bound():
    scene = stability._sphere_scene()
    truth = stability.truth_buffers(scene.surface, scene.model, scene.camera)
    got = {k: v.copy() for k, v in truth.items() if k != "ambiguous"}
    got["color"] = np.zeros((*got["mask"].shape, 4))
    got["weight"] = got["mask"].astype(float)
    bound = stability.CPU_EXACT
    assert not stability.judge(stability.compare_buffers(got, truth, scene.length, bound), bound)
    rows = np.flatnonzero(got["mask"].any(axis=1))
    got["depth"][rows[:len(rows) // 2]] += 1e-6 * scene.length  # a band of the sphere moved back
    got["depth"][~got["mask"]] = np.inf
    failures = stability.judge(stability.compare_buffers(got, truth, scene.length, bound), bound)
    assert any("depth within" in f for f in failures)
    got["normal"][got["mask"]] = [0.0, 0.0, 1.0]
    got["position"][0, 0] = np.nan
    m = stability.compare_buffers(got, truth, scene.length, bound)
    assert m.nan_count == 3 and any("normal within" in f for f in stability.judge(m, bound))


def test_truth_is_extended_precision_ray_quadric():
    surface = stability.QuadricSurface.sphere((0.0, 0.0, 0.0), 1.0)
    o = np.array([[0.0, 0.0, 5.0], [0.6, 0.0, 5.0], [1.0, 0.0, 5.0], [2.0, 0.0, 5.0]])
    d = np.tile([0.0, 0.0, -1.0], (4, 1))
    t, slope = surface.roots(o, d)
    assert t[0].tolist() == [4.0, 6.0] and t[2].tolist() == [5.0, 5.0]  # exact, and the tangent double root
    assert np.abs(t[1].astype(np.float64) - [4.2, 5.8]).max() < 1e-15
    assert np.isnan(t[3]).all() and slope[0, 0] < 0 < slope[0, 1]
    plane = stability.QuadricSurface.plane((0.0, 0.0, 1.0))
    t, _ = plane.roots(o[:1], np.array([[1.0, 0.0, 0.0]]))  # parallel: no root
    assert np.isnan(t).all()


def test_huge_perspective_clip_range_renders_the_model():
    # far / near = 1e17: the far plane cannot be recovered from the
    # projection matrix (it came back as -inf and culled every node).
    model, _ = stability.sphere_at()
    cam = Camera(eye=(0.0, 0.0, 3.0), near=1e-4, far=1e13, fov_y_deg=50, width=32, height=32)
    assert raycast.render(model, cam)["mask"].sum() > 300


def test_unknown_stage_is_refused():
    with pytest.raises(SlimInputError, match="unknown stability stage"):
        stability.cases(["cpu", "quantum"])


def test_gpu_cases_without_a_renderer_are_skipped_not_failed():
    case = stability.cases(["gpu"])[0]
    result = stability.run_case(case, stability.Env())
    assert result.skipped and not result.failures and not result.passed


def test_table_lists_cases_bounds_and_results():
    results = [stability.run_case(c, ENV) for c in stability.cases(["cpu"])[:6]]
    text = stability.format_table(results)
    lines = text.splitlines()
    assert lines[0].split()[:2] == ["case", "stage"] and len(lines) == 2 + len(results)
    md = stability.format_table(results, markdown=True)
    assert md.startswith("| case | stage |") and md.count("\n") == len(results) + 1
    assert "pass" in md and "distance <=" in md


def test_cli_prints_the_table(capsys):
    from slim_addon.cli.main import main

    assert main(["stability", "--stages", "cpu", "--cases", "plane stored", "--markdown"]) == 0
    out = capsys.readouterr().out
    assert out.count("| plane stored at degree") == 3 and "3 of 3 cases passed" in out
    assert main(["stability", "--stages", "cpu", "--cases", "no such case"]) == 1
    assert "no stability case matches" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["stability", "--stages", "cpu,nope"])
    assert exc.value.code == 2
