"""Every case of the chosen stages in table order, and running them."""

from __future__ import annotations

import time

from slim_addon.core.errors import SlimError, SlimInputError

from .base import STAGES, CaseResult, Env, StabilityCase
from .cpu import _solver_cases, cpu_render_case
from .fit import _fit_cases
from .gpu import gpu_render_case
from .metrics import judge
from .polygonize import _polygonize_cases
from .scenes import _render_scenes, gpu_controls


def cases(stages=None) -> list[StabilityCase]:
    """Every case of the given stages (default all), in table order."""
    wanted = STAGES if stages is None else tuple(stages)
    unknown = [s for s in wanted if s not in STAGES]
    if unknown:
        raise SlimInputError(f"unknown stability stage(s) {unknown}: choose from {', '.join(STAGES)}")
    out = []
    scenes = _render_scenes()
    if "cpu" in wanted:
        out += _solver_cases()
        out += [cpu_render_case(n, d, cpu_bound, build) for n, d, build, cpu_bound, _ in scenes]
    if "gpu" in wanted:
        controls = gpu_controls()
        out += [gpu_render_case(n, d, gpu_bound, build, controls.get(n)) for n, d, build, _, gpu_bound in scenes
                if gpu_bound is not None]
    if "fit" in wanted:
        out += _fit_cases()
    if "polygonize" in wanted:
        out += _polygonize_cases()
    return out


def run_case(case: StabilityCase, env: Env | None = None) -> CaseResult:
    env = env or Env()
    if case.stage == "gpu" and env.gpu_render is None:
        return CaseResult(case, None, [], 0.0, skipped="no GPU renderer (needs Blender's gpu module)")
    t0 = time.perf_counter()
    try:
        m = case.measure(env, case.bound)
    except SlimError as exc:  # a clean error: wanted by some cases, a failure elsewhere
        seconds = time.perf_counter() - t0
        text = f"{type(exc).__name__}: {exc}"
        wanted = case.bound.error or case.bound.accept_error
        if wanted and wanted in text:
            return CaseResult(case, None, [], seconds, raised=text)
        return CaseResult(case, None, [f"raised {type(exc).__name__}: {exc}"], seconds)
    failures = judge(m, case.bound)
    if case.bound.error:
        failures.append(f"raised nothing, expected an error with '{case.bound.error}'")
    seconds = time.perf_counter() - t0
    if case.open_finding:
        if failures:
            return CaseResult(case, m, failures, seconds, open=True)
        failures = [f"meets its bound: the open finding ({case.open_finding}) is fixed; remove it"]
    return CaseResult(case, m, failures, seconds)


def run_cases(stages=None, env: Env | None = None, progress=None) -> list[CaseResult]:
    env = env or Env()
    out = []
    for case in cases(stages):
        result = run_case(case, env)
        if progress is not None:
            progress(result)
        out.append(result)
    return out
