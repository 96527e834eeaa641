"""The README's picture of what a SLIM surface is, in 2D:

    .venv/bin/python tools/make_explainer_figure.py [docs/images/slim_explained.svg]

A closed curve is covered by support circles; each carries its own
low-degree implicit polynomial (here the osculating parabola of the curve at
the circle's centre, g(u) = n.u - k/2 (t.u)^2 in the radius-scaled local
frame u = (x - c) / r), drawn where it lies inside its circle. The surface is
their partition-of-unity blend, f = sum w_i g_i / sum w_i with
w = (1 - |u|^2)^2 (black). One viewing ray shows how the renderer evaluates
it (docs/RENDERING.md): the roots of the nodes near the first hit (crosses)
and their weighted blend (the dot), a ray-wise approximation of f = 0 that
an inset magnifies.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

NODES = 16
SUPPORT = 1.6  # support radius / spacing of the centres along the curve
SIZE, SCALE = 560, 150.0  # picture width in px, px per unit
COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#17becf", "#e377c2"]


def curve(theta):
    """A star-shaped closed curve, its points, unit tangents, outward normals and curvature."""
    r = 1.0 + 0.18 * np.sin(3 * theta) + 0.07 * np.cos(5 * theta)
    dr = 0.54 * np.cos(3 * theta) - 0.35 * np.sin(5 * theta)
    ddr = -1.62 * np.sin(3 * theta) - 1.75 * np.cos(5 * theta)
    x, y = r * np.cos(theta), r * np.sin(theta)
    dx, dy = dr * np.cos(theta) - r * np.sin(theta), dr * np.sin(theta) + r * np.cos(theta)
    ddx = ddr * np.cos(theta) - 2 * dr * np.sin(theta) - r * np.cos(theta)
    ddy = ddr * np.sin(theta) + 2 * dr * np.cos(theta) - r * np.sin(theta)
    speed = np.hypot(dx, dy)
    tangent = np.stack([dx, dy], -1) / speed[..., None]
    normal = np.stack([tangent[..., 1], -tangent[..., 0]], -1)  # outward for a counter-clockwise curve
    kappa = (dx * ddy - dy * ddx) / speed ** 3  # > 0 where the curve bends towards the inside
    return np.stack([x, y], -1), tangent, normal, kappa


def nodes():
    theta = 2 * math.pi * (np.arange(NODES) + 0.5) / NODES
    centers, tangents, normals, kappa = curve(theta)
    spacing = np.linalg.norm(centers - np.roll(centers, 1, axis=0), axis=1)
    radii = SUPPORT * np.maximum(spacing, np.roll(spacing, -1))
    return centers, radii, tangents, normals, kappa


def local_values(points, centers, radii, tangents, normals, kappa):
    """g_i at every point, in each node's radius-scaled frame, and the weights."""
    u = (points[:, None, :] - centers[None]) / radii[None, :, None]
    along = np.einsum("pnk,nk->pn", u, tangents)
    across = np.einsum("pnk,nk->pn", u, normals)
    g = across + 0.5 * kappa * radii * along ** 2  # the osculating parabola, bending inwards
    rho2 = np.sum(u * u, axis=-1)
    w = np.where(rho2 < 1, (1 - rho2) ** 2, 0.0)
    return g, w


def blended_contour(grid_n: int, bounds: float, node_data):
    """Zero contour of f = sum w g / sum w by marching squares, as segments."""
    xs = np.linspace(-bounds, bounds, grid_n)
    gx, gy = np.meshgrid(xs, xs, indexing="xy")
    pts = np.stack([gx.ravel(), gy.ravel()], -1)
    g, w = local_values(pts, *node_data)
    wsum = w.sum(1)
    f = np.where(wsum > 0, (w * g).sum(1) / np.where(wsum > 0, wsum, 1), np.nan).reshape(grid_n, grid_n)
    segments = []
    for i in range(grid_n - 1):
        for j in range(grid_n - 1):
            corners = [(i, j), (i, j + 1), (i + 1, j + 1), (i + 1, j)]
            vals = [f[a, b] for a, b in corners]
            if any(math.isnan(v) for v in vals):
                continue
            cuts = []
            for k in range(4):
                (a0, b0), (a1, b1) = corners[k], corners[(k + 1) % 4]
                v0, v1 = vals[k], vals[(k + 1) % 4]
                if (v0 < 0) != (v1 < 0):
                    s = v0 / (v0 - v1)
                    cuts.append((xs[b0] + s * (xs[b1] - xs[b0]), xs[a0] + s * (xs[a1] - xs[a0])))
            if len(cuts) == 2:
                segments.append(cuts)
            elif len(cuts) == 4:
                segments += [cuts[:2], cuts[2:]]
    return segments


def ray_hits(origin, direction, node_data):
    """Each node's nearest entering root inside its support along the ray: t per node (nan: none)."""
    centers, radii, tangents, normals, kappa = node_data
    m = (origin - centers) / radii[:, None]
    d = direction / radii[:, None]
    a_t, b_t = np.einsum("nk,nk->n", m, tangents), np.einsum("nk,nk->n", d, tangents)
    a_n, b_n = np.einsum("nk,nk->n", m, normals), np.einsum("nk,nk->n", d, normals)
    h = 0.5 * kappa * radii  # g(t) = a_n + b_n t + h (a_t + b_t t)^2
    qa, qb, qc = h * b_t ** 2, b_n + 2 * h * a_t * b_t, a_n + h * a_t ** 2
    disc = qb ** 2 - 4 * qa * qc
    out = np.full(len(radii), np.nan)
    for i in range(len(radii)):
        if abs(qa[i]) < 1e-12:
            roots = [-qc[i] / qb[i]] if qb[i] != 0 else []
        elif disc[i] >= 0:
            q = -0.5 * (qb[i] + math.copysign(math.sqrt(disc[i]), qb[i]))
            roots = sorted([q / qa[i], qc[i] / q] if q != 0 else [0.0])
        else:
            roots = []
        for t in roots:
            u = m[i] + t * d[i]
            entering = qb[i] + 2 * qa[i] * t <= 0  # g falls: the ray enters the solid (back faces are culled)
            if t > 0 and u @ u < 1 and entering:
                out[i] = t
                break
    return out


def blended_contour_window(grid_n, center, half, node_data):
    """blended_contour over the square window centre +- half."""
    shifted = (node_data[0] - center,) + tuple(node_data[1:])
    return [[(a[0] + center[0], a[1] + center[1]) for a in seg] for seg in blended_contour(grid_n, half, shifted)]


def scene(X, Y, scale, node_data, ray, contour) -> list[str]:
    """The picture's elements under the transform (X, Y), `scale` px per unit."""
    centers, radii, tangents, normals, kappa = node_data
    out = []
    for c, r in zip(centers, radii):
        out.append(f'<circle cx="{X(c):.1f}" cy="{Y(c):.1f}" r="{scale * r:.1f}" fill="none" '
                   f'stroke="#bbb" stroke-width="0.8"/>')
    for i, (c, r, t, n, k) in enumerate(zip(*node_data)):
        s = np.linspace(-1, 1, 400)
        local = s[:, None] * t - (0.5 * k * r * s ** 2)[:, None] * n  # g(u) = 0 on the parabola
        pts = c + r * local[np.sum(local ** 2, axis=1) < 1]
        d = " ".join(f"{'M' if j == 0 else 'L'}{X(p):.1f},{Y(p):.1f}" for j, p in enumerate(pts))
        out.append(f'<path d="{d}" fill="none" stroke="{COLORS[i % len(COLORS)]}" stroke-width="1.6" '
                   f'opacity="0.85"/>')
        out.append(f'<circle cx="{X(c):.1f}" cy="{Y(c):.1f}" r="2" fill="{COLORS[i % len(COLORS)]}"/>')
    for a, b in contour:
        out.append(f'<line x1="{X(a):.1f}" y1="{Y(a):.1f}" x2="{X(b):.1f}" y2="{Y(b):.1f}" stroke="black" '
                   f'stroke-width="2.2" stroke-linecap="round"/>')
    origin, direction, t, t_blend = ray
    end = origin + 3.3 * direction
    out.append(f'<line x1="{X(origin):.1f}" y1="{Y(origin):.1f}" x2="{X(end):.1f}" y2="{Y(end):.1f}" '
               f'stroke="#444" stroke-width="1" stroke-dasharray="4,3"/>')
    p = origin + t_blend * direction
    out.append(f'<circle cx="{X(p):.1f}" cy="{Y(p):.1f}" r="5" fill="#ffcc00" stroke="black"/>')
    for i in np.flatnonzero(~np.isnan(t)):
        q = origin + t[i] * direction
        out.append(f'<path d="M{X(q) - 4:.1f},{Y(q) - 4:.1f} l8,8 m0,-8 l-8,8" stroke="{COLORS[i % len(COLORS)]}" '
                   f'stroke-width="1.6"/>')
    return out


def svg(path: Path) -> None:
    node_data = nodes()
    radii = node_data[1]
    # One viewing ray from the left, as the renderer's passes see it.
    origin, direction = np.array([-1.75, 0.62]), np.array([1.0, -0.12]) / math.hypot(1.0, 0.12)
    t = ray_hits(origin, direction, node_data)
    hit = ~np.isnan(t)
    t_hat = np.nanmin(t)
    near = hit & (np.abs(np.where(hit, t, np.inf) - t_hat) <= 0.5 * radii)  # KAPPA = 0.5
    u = (origin + t[near][:, None] * direction - node_data[0][near]) / radii[near][:, None]
    w = (1 - np.sum(u * u, axis=1)) ** 2
    t_blend = float(np.sum(w * t[near]) / np.sum(w))
    ray = (origin, direction, np.where(near, t, np.nan), t_blend)
    width, height = SIZE + 380, SIZE
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'font-family="sans-serif" font-size="12">', '<rect width="100%" height="100%" fill="white"/>']
    out += scene(lambda p: SIZE / 2 + SCALE * p[0], lambda p: height / 2 - SCALE * p[1], SCALE, node_data, ray,
                 blended_contour(240, 1.6, node_data))
    out.append(f'<text x="{SIZE / 2 + SCALE * origin[0]:.1f}" y="{height / 2 - SCALE * origin[1] - 8:.1f}">'
               f'eye ray</text>')
    # Inset: the neighbourhood of the hit, magnified, so every node's root shows.
    focus = origin + t_blend * direction
    zoom, box = 8.0, (SIZE + 20, 230, 300, 280)  # x, y, w, h
    bx, by, bw, bh = box
    half = 0.6 * max(bw, bh) / (SCALE * zoom)
    out.append(f'<clipPath id="inset"><rect x="{bx}" y="{by}" width="{bw}" height="{bh}"/></clipPath>')
    out.append(f'<g clip-path="url(#inset)"><rect x="{bx}" y="{by}" width="{bw}" height="{bh}" fill="white"/>')
    out += scene(lambda p: bx + bw / 2 + SCALE * zoom * (p[0] - focus[0]),
                 lambda p: by + bh / 2 - SCALE * zoom * (p[1] - focus[1]), SCALE * zoom, node_data, ray,
                 blended_contour_window(160, focus, half, node_data))
    out.append("</g>")
    out.append(f'<rect x="{bx}" y="{by}" width="{bw}" height="{bh}" fill="none" stroke="#444"/>')
    out.append(f'<text x="{bx}" y="{by + bh + 16}" font-size="11" fill="#555">around the hit, {zoom:g}x: '
               f'{int(near.sum())} nodes blend their roots,</text>')
    out.append(f'<text x="{bx}" y="{by + bh + 30}" font-size="11" fill="#555">a ray-wise approximation of the '
               f'black curve</text>')
    legend = [("support spheres (here circles)", '<circle cx="0" cy="-4" r="7" fill="none" stroke="#bbb"/>'),
              ("each node's own quadric, inside its support",
               '<path d="M-9,-4 l18,0" stroke="#d62728" stroke-width="1.6"/>'),
              ("their partition-of-unity blend: the surface",
               '<path d="M-9,-4 l18,0" stroke="black" stroke-width="2.2"/>'),
              ("a ray's root in each node near the first hit",
               '<path d="M-4,-8 l8,8 m0,-8 l-8,8" stroke="#444" stroke-width="1.6"/>'),
              ("blended with the same weights: the renderer's hit",
               '<circle cx="0" cy="-4" r="5" fill="#ffcc00" stroke="black"/>')]
    for k, (text, mark) in enumerate(legend):
        out.append(f'<g transform="translate({SIZE + 25},{40 + 28 * k})">{mark}<text x="16" y="0">{text}</text></g>')
    out.append(f'<text x="{SIZE + 25}" y="{40 + 28 * len(legend) + 8}" font-size="11" fill="#555">'
               f'{NODES} nodes, each a degree-2 polynomial in its own frame</text>')
    out.append("</svg>")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    tmp.write_text("\n".join(out) + "\n")
    tmp.replace(path)


def main(argv) -> int:
    path = Path(argv[1]) if len(argv) > 1 else Path(__file__).resolve().parent.parent / "docs" / "images" / "slim_explained.svg"
    svg(path)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
