"""Buffers against buffers (depth, normal, garbage) and a measurement
against its bound."""

from __future__ import annotations

import math

import numpy as np

from .base import Bound, Measurement, _fmt, _value


def buffer_garbage(buffers: dict) -> int:
    """NaN/Inf where the buffer contract allows none, plus depth that is
    not finite on hits or not +inf on misses."""
    bad = 0
    for key in ("position", "normal", "color", "weight"):
        if key in buffers:
            bad += int(np.count_nonzero(~np.isfinite(buffers[key])))
    mask, depth = buffers["mask"], buffers["depth"]
    bad += int(np.count_nonzero(~np.isfinite(depth[mask])))
    bad += int(np.count_nonzero(~np.isposinf(depth[~mask])))
    return bad


def compare_buffers(got: dict, expected: dict, scale: float, bound: Bound) -> Measurement:
    """Depth and normal errors of `got` against `expected` over the union
    of their masks (a pixel only one covers fails both tests)."""
    g_mask, e_mask = got["mask"], expected["mask"]
    skip = expected.get("ambiguous", np.zeros_like(e_mask))
    union = (g_mask | e_mask) & ~skip
    both = g_mask & e_mask & ~skip
    covered = int(union.sum())
    expected_depth = expected["depth"][both].astype(np.float64)
    depth_err = np.abs(got["depth"][both].astype(np.float64) - expected_depth) / scale
    if bound.float32:  # the stored value alone may be off by half an ulp; allow one
        depth_err = np.maximum(depth_err - np.spacing(np.abs(expected_depth).astype(np.float32)) / scale, 0.0)
    angle = angle_deg(got["normal"][both], expected["normal"][both])
    m = Measurement(covered=covered, nan_count=buffer_garbage(got))
    m.extra["mask_mismatch"] = int(covered - both.sum())
    m.extra["extra_hits"] = int(np.count_nonzero(g_mask & ~e_mask & ~skip))  # covered only by `got`
    m.extra["left_out"] = int(skip.sum())
    m.extra["iou"] = float(both.sum() / covered) if covered else 1.0
    if both.any():
        m.depth_worst = float(np.nanmax(depth_err))
        m.normal_worst = float(np.nanmax(angle))
    if covered:
        if bound.depth is not None:
            m.depth_ok = float(np.count_nonzero(depth_err <= bound.depth) / covered)
        if bound.normal_deg is not None:
            m.normal_ok = float(np.count_nonzero(angle <= bound.normal_deg) / covered)
    return m


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between rows in degrees, atan2(|a x b|, a.b): accurate down to
    1e-14 (arccos of the dot product bottoms out at ~1e-6 degrees)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.einsum("...i,...i->...", a, b)))


def judge(m: Measurement, bound: Bound) -> list[str]:
    """The parts of `bound` that `m` misses (empty: it passes)."""
    out = []
    if m.nan_count > bound.nan:
        out.append(f"{m.nan_count} NaN/Inf values")
    if m.covered < bound.min_covered:
        out.append(f"covers {m.covered} < {bound.min_covered}: the case tests nothing")
    if bound.max_covered is not None and m.covered > bound.max_covered:
        out.append(f"covers {m.covered} > {bound.max_covered}")
    if m.covered:
        # Per-pixel fractions for render cases; the worst value for sweeps.
        if bound.depth is not None:
            if not math.isnan(m.depth_ok):
                if not m.depth_ok >= bound.depth_fraction:
                    out.append(f"depth within {_fmt(bound.depth)} on {_fmt(m.depth_ok)} < {bound.depth_fraction}")
            elif not m.depth_worst <= bound.depth:
                out.append(f"depth {_fmt(m.depth_worst)} > {_fmt(bound.depth)}")
        if bound.normal_deg is not None:
            if not math.isnan(m.normal_ok):
                if not m.normal_ok >= bound.normal_fraction:
                    out.append(f"normal within {_fmt(bound.normal_deg)} deg on {_fmt(m.normal_ok)} "
                               f"< {bound.normal_fraction}")
            elif not m.normal_worst <= bound.normal_deg:
                out.append(f"normal {_fmt(m.normal_worst)} deg > {_fmt(bound.normal_deg)}")
        if bound.distance is not None and not m.distance_worst <= bound.distance:
            out.append(f"distance {_fmt(m.distance_worst)} > {_fmt(bound.distance)}")
    for check in bound.checks:
        value = _value(m, check.name)
        if not check.holds(value):
            out.append(f"{check.name} = {_fmt(value)}, need {check.op} {_fmt(check.limit)}")
    return out
