"""The vocabulary of the stability cases: bounds, checks, measurements,
cases and their results, the GPU targets, number formatting."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

STAGES = ("cpu", "gpu", "fit", "polygonize")
LONG = np.longdouble  # 80-bit on x86-64: truth has ~3 more digits than float64


# The GPU renderer's targets (issue 4), also the floor every render case meets.
GPU_DEPTH = 1e-4
GPU_DEPTH_FRACTION = 0.995
GPU_NORMAL_DEG = 1.0
GPU_NORMAL_FRACTION = 0.99

IMAGE = 64  # pixels a side for render cases (odd sizes where a ray must be exact)


@dataclass(frozen=True)
class Check:
    """A named measured quantity that must satisfy `op` against `limit`."""

    name: str
    op: str  # "<=", ">=", "=="
    limit: float

    def holds(self, value) -> bool:
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return False
        if self.op == "<=":
            return value <= self.limit
        if self.op == ">=":
            return value >= self.limit
        return value == self.limit

    def text(self) -> str:
        return f"{self.name} {self.op} {_fmt(self.limit)}"


@dataclass(frozen=True)
class Bound:
    depth: float | None = None  # depth error / length scale ...
    depth_fraction: float = 1.0  # ... on at least this fraction of covered pixels
    normal_deg: float | None = None
    normal_fraction: float = 1.0
    distance: float | None = None  # worst distance error / length scale (solver, fit, mesh)
    min_covered: int = 1  # fewer covered pixels/samples would test nothing
    max_covered: int | None = None  # 0 where everything must miss
    nan: int = 0  # NaN/Inf allowed (always 0)
    checks: tuple[Check, ...] = ()
    diagonal: bool = False  # errors relative to the model's diagonal even where the scene has its own scale
    float32: bool = False  # depth is a float32 buffer: one float32 ulp of the depth is allowed on top
    error: str = ""  # the case must raise a SlimError whose message contains this
    accept_error: str = ""  # a SlimError whose type or message contains this also passes
    info: tuple[str, ...] = ()  # measured quantities shown in the table without a bound

    def text(self) -> str:
        parts = []
        if self.depth is not None:
            parts.append(f"depth <= {_fmt(self.depth)}" + _frac(self.depth_fraction))
        if self.normal_deg is not None:
            parts.append(f"normal <= {_fmt(self.normal_deg)} deg" + _frac(self.normal_fraction))
        if self.distance is not None:
            parts.append(f"distance <= {_fmt(self.distance)}")
        if self.max_covered is not None:
            parts.append(f"covered <= {self.max_covered}")
        parts += [c.text() for c in self.checks]
        if self.error:
            parts.append(f"raises '{self.error}'")
        return "; ".join(parts) or "no NaN"


GPU_BOUND = Bound(depth=GPU_DEPTH, depth_fraction=GPU_DEPTH_FRACTION, normal_deg=GPU_NORMAL_DEG,
                  normal_fraction=GPU_NORMAL_FRACTION, diagonal=True, float32=True)


@dataclass
class Measurement:
    covered: int = 0  # pixels (render) or samples (solver, fit, mesh) measured
    depth_worst: float = math.nan  # / length scale
    depth_ok: float = math.nan  # fraction of covered within the bound's depth
    normal_worst: float = math.nan  # degrees
    normal_ok: float = math.nan
    distance_worst: float = math.nan  # / length scale
    nan_count: int = 0
    extra: dict = field(default_factory=dict)  # named quantities for Bound.checks


@dataclass
class Env:
    """What a run needs from outside the core."""

    gpu_render: Callable | None = None  # (model, camera, options) -> buffers
    gpu_device: str = ""
    cache: dict = field(default_factory=dict)


@dataclass(frozen=True)
class StabilityCase:
    name: str
    stage: str
    description: str
    bound: Bound
    measure: Callable[[Env, Bound], Measurement] = field(compare=False, repr=False)
    # A known miss of the bound, explained (docs/STABILITY.md, "Open
    # findings"): the case is reported "open", not "pass"; the day it meets
    # its bound it fails until this is removed (like a strict xfail).
    open_finding: str = ""


@dataclass
class CaseResult:
    case: StabilityCase
    measurement: Measurement | None
    failures: list[str]  # the parts of the bound missed (for an open case: the known misses)
    seconds: float
    skipped: str = ""  # why the case did not run
    raised: str = ""  # the clean error a case expected
    open: bool = False  # missed its bound the way its open finding says

    @property
    def passed(self) -> bool:
        return not self.skipped and not self.open and not self.failures

    @property
    def status(self) -> str:
        """One of STATUSES: what the table's result column starts with."""
        if self.skipped:
            return "skipped"
        if self.open:
            return "open"
        return "FAIL" if self.failures else "pass"


STATUSES = ("pass", "FAIL", "open", "skipped")


def _fmt(x) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if isinstance(x, (int, np.integer)) and not isinstance(x, bool):
        return str(int(x))
    x = float(x)
    if x == 0:
        return "0"
    if math.isinf(x):
        return "inf"
    if 1e-3 <= abs(x) < 1e4:
        return f"{x:.4g}"
    return f"{x:.2e}"


def _frac(f: float) -> str:
    return "" if f >= 1.0 else f" on {100 * f:g}%"


def _value(m: Measurement, name: str):
    value = m.extra.get(name, getattr(m, name, None))
    return int(value) if isinstance(value, (bool, np.bool_)) else value
