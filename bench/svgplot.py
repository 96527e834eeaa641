"""Small dependency-free SVG line plots for the benchmark pages.

One job: draw named series of (x, y) points on log or linear axes, with a
title and a caption line (the device and date of the run that measured
them), so every figure states where its numbers come from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from html import escape
from pathlib import Path

COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf", "#7f7f7f"]


@dataclass
class Series:
    name: str
    points: list[tuple[float, float]]
    color: str | None = None
    line: str = "solid"  # 'solid' | 'dashed' | 'dotted' | 'none'
    marker: str = "circle"  # 'circle' | 'square' | 'none'
    labels: list[str] = field(default_factory=list)  # optional text per point


class _Axis:
    def __init__(self, values: list[float], log: bool, lo_px: float, hi_px: float) -> None:
        self.log = log
        self.lo_px, self.hi_px = lo_px, hi_px
        if log:
            values = [v for v in values if v > 0]
            self.lo = 10 ** math.floor(math.log10(min(values)))
            self.hi = 10 ** math.ceil(math.log10(max(values)))
            if self.hi <= self.lo:
                self.hi = self.lo * 10
        else:
            lo, hi = min(values + [0.0]), max(values)
            step = _nice_step((hi - lo) / 5 or 1.0)
            self.lo, self.hi = math.floor(lo / step) * step, math.ceil(hi / step) * step or step
            self.step = step

    def _unit(self, v: float) -> float:
        if self.log:
            return (math.log10(v) - math.log10(self.lo)) / (math.log10(self.hi) - math.log10(self.lo))
        return (v - self.lo) / (self.hi - self.lo)

    def px(self, v: float) -> float:
        return self.lo_px + self._unit(v) * (self.hi_px - self.lo_px)

    def ticks(self) -> list[float]:
        if self.log:
            return [10.0 ** e for e in range(round(math.log10(self.lo)), round(math.log10(self.hi)) + 1)]
        n = round((self.hi - self.lo) / self.step)
        return [self.lo + k * self.step for k in range(n + 1)]

    def usable(self, v) -> bool:
        return v is not None and math.isfinite(v) and (v > 0 or not self.log)


def _nice_step(raw: float) -> float:
    base = 10 ** math.floor(math.log10(raw))
    return next(m * base for m in (1, 2, 5, 10) if m * base >= raw)


DASHES = {"solid": "", "dashed": ' stroke-dasharray="6,3"', "dotted": ' stroke-dasharray="1.5,2.5"'}


def _tick_text(v: float) -> str:
    return f"{v:g}"


def line_plot(path: Path, series: list[Series], *, title: str, caption: str, xlabel: str, ylabel: str,
              logx: bool = True, logy: bool = True, width: int = 700, height: int = 460) -> Path:
    """Write the plot to `path` (an .svg file) and return the path. Points
    that a log axis cannot show (<= 0, NaN, inf) are left out. `caption`
    may hold several lines."""
    captions = caption.split("\n")
    left, right, top, bottom = 70, 200, 40, 56 + 13 * len(captions)
    height += 13 * (len(captions) - 1)
    xs = [x for s in series for x, _ in s.points if x is not None and math.isfinite(x) and (x > 0 or not logx)]
    ys = [y for s in series for _, y in s.points if y is not None and math.isfinite(y) and (y > 0 or not logy)]
    if not xs or not ys:
        raise ValueError(f"nothing to plot in {path}")
    ax = _Axis(xs, logx, left, width - right)
    ay = _Axis(ys, logy, height - bottom, top)
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'font-family="sans-serif" font-size="11">',
           '<rect width="100%" height="100%" fill="white"/>',
           f'<text x="{(left + width - right) / 2}" y="22" text-anchor="middle" font-size="13">{escape(title)}</text>']
    for t in ax.ticks():
        x = ax.px(t)
        out.append(f'<line x1="{x:.1f}" y1="{top}" x2="{x:.1f}" y2="{height - bottom}" stroke="#ddd"/>')
        out.append(f'<text x="{x:.1f}" y="{height - bottom + 15}" text-anchor="middle">{_tick_text(t)}</text>')
    for t in ay.ticks():
        y = ay.px(t)
        out.append(f'<line x1="{left}" y1="{y:.1f}" x2="{width - right}" y2="{y:.1f}" stroke="#ddd"/>')
        out.append(f'<text x="{left - 5}" y="{y + 4:.1f}" text-anchor="end">{_tick_text(t)}</text>')
    out.append(f'<rect x="{left}" y="{top}" width="{width - left - right}" height="{height - top - bottom}" '
               f'fill="none" stroke="#888"/>')
    out.append(f'<text x="{(left + width - right) / 2}" y="{height - bottom + 34}" text-anchor="middle">'
               f'{escape(xlabel)}{" (log)" if logx else ""}</text>')
    out.append(f'<text x="16" y="{(top + height - bottom) / 2}" text-anchor="middle" '
               f'transform="rotate(-90 16 {(top + height - bottom) / 2})">{escape(ylabel)}{" (log)" if logy else ""}</text>')
    for k, text in enumerate(captions):
        out.append(f'<text x="{left}" y="{height - 8 - 13 * (len(captions) - 1 - k)}" font-size="10" '
                   f'fill="#555">{escape(text)}</text>')
    legend_y = top + 10
    for i, s in enumerate(series):
        color = s.color or COLORS[i % len(COLORS)]
        pts = [(x, y, s.labels[j] if j < len(s.labels) else "") for j, (x, y) in enumerate(s.points)
               if ax.usable(x) and ay.usable(y)]
        if not pts:
            continue
        dash = DASHES.get(s.line, "")
        d = " ".join(f"{'M' if j == 0 else 'L'}{ax.px(x):.1f},{ay.px(y):.1f}" for j, (x, y, _) in enumerate(pts))
        if s.line != "none":
            out.append(f'<path d="{d}" fill="none" stroke="{color}" stroke-width="1.5"{dash}/>')
        for x, y, label in pts:
            cx, cy = ax.px(x), ay.px(y)
            if s.marker == "circle":
                out.append(f'<circle cx="{cx:.1f}" cy="{cy:.1f}" r="3" fill="{color}"/>')
            elif s.marker == "square":
                out.append(f'<rect x="{cx - 3:.1f}" y="{cy - 3:.1f}" width="6" height="6" fill="white" '
                           f'stroke="{color}"/>')
            if label:
                out.append(f'<text x="{cx + 5:.1f}" y="{cy - 5:.1f}" font-size="9" fill="{color}">{escape(label)}</text>')
        lx = width - right + 12
        out.append(f'<line x1="{lx}" y1="{legend_y - 4}" x2="{lx + 22}" y2="{legend_y - 4}" stroke="{color}" '
                   f'stroke-width="1.5"{dash}/>')
        if s.marker == "circle":
            out.append(f'<circle cx="{lx + 11}" cy="{legend_y - 4}" r="3" fill="{color}"/>')
        elif s.marker == "square":
            out.append(f'<rect x="{lx + 8}" y="{legend_y - 7}" width="6" height="6" fill="white" stroke="{color}"/>')
        out.append(f'<text x="{lx + 28}" y="{legend_y}" fill="{color}">{escape(s.name)}</text>')
        legend_y += 15
    out.append("</svg>")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text("\n".join(out) + "\n")
    tmp.replace(path)
    return path
