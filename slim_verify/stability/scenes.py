"""The render scenes shared by the cpu and gpu stages: a model, a camera and
what the picture must be; `render_scenes` lists them with both bounds."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np

from slim_addon.core.model import SlimModel
from slim_addon.core.model.polynomial import N_MONOMIALS
from slim_addon.core.render import raycast
from slim_addon.core.render.camera import Camera
from slim_addon.core.render.options import RenderOptions

from .. import shapes
from .base import GPU_BOUND, IMAGE, Bound, Check, Env
from .models import (_moved_camera, _tiny_neighbours_model, ELLIPSOID_AXES, ellipsoid_at, framing,
                     grid_plane_model, quadric_nodes, sheets_model, sphere_at, unit_sphere)
from .truth import QuadricSurface


@dataclass
class Scene:
    """A model, a camera and what the picture must be (an analytic surface,
    or a reference scene the picture must equal, moved by `offset`)."""

    model: SlimModel
    camera: Camera
    surface: object = None
    options: RenderOptions = field(default_factory=RenderOptions)
    scale: float | None = None  # length scale of depth errors (default: the diagonal)
    reference: "Scene | None" = None  # translation invariance: same picture as this scene

    @property
    def length(self) -> float:
        return self.scale if self.scale is not None else self.model.diagonal()


SceneFn = Callable[[], Scene]


def _scene(env: Env, key: str, build: SceneFn) -> Scene:
    if key not in env.cache:
        env.cache[key] = build()
    return env.cache[key]


def _reference(env: Env, key: str, scene: Scene, dtype=np.float64) -> dict:
    ck = (key, "ref", np.dtype(dtype).name)
    if ck not in env.cache:
        env.cache[ck] = raycast.render(scene.model, scene.camera, scene.options, dtype=dtype)
    return env.cache[ck]


def _plane_scene(degree: int) -> Scene:
    model, surface = grid_plane_model(degree=degree, normal=(0.3, -0.2, 1.0))
    cam = Camera(eye=(0.8, -1.1, 2.6), target=(0.0, 0.0, 0.0), fov_y_deg=45, near=0.1, far=20.0,
                 width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface)


def _nearly_planar_scene() -> Scene:
    # F = z + eps |x|^2: in every node the quadratic part is 1e-8 of the linear one.
    radius = 1.5 / 8 * math.sqrt(2)
    eps = 1e-8 / radius
    surface = QuadricSurface(eps * np.eye(3), np.array([0.0, 0.0, 1.0]), 0.0)
    plane, _ = grid_plane_model()
    model = quadric_nodes(surface, plane.centers, plane.radii)
    cam = Camera(eye=(0.8, -1.1, 2.6), target=(0.0, 0.0, 0.0), fov_y_deg=45, near=0.1, far=20.0,
                 width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface)


def _parallel_scene(height: float, projection: str = "perspective") -> Scene:
    # Odd image height: the middle row's rays have d.z == 0 exactly.
    model, surface = grid_plane_model(normal=(0.0, 0.0, 1.0))
    cam = Camera(projection, eye=(0.0, -3.0, height), target=(0.0, 0.0, height), up=(0.0, 0.0, 1.0),
                 fov_y_deg=50, ortho_height=2.0, near=0.1, far=20.0, width=IMAGE + 1, height=IMAGE + 1)
    return Scene(model, cam, surface)


def _sphere_scene(offset=(0.0, 0.0, 0.0), scale: float = 1.0, projection="perspective", **cam_kw) -> Scene:
    model, surface = sphere_at(offset, scale)
    return Scene(model, framing(offset, scale, projection=projection, **cam_kw), surface)


def _ellipsoid_scene(offset) -> Scene:
    model, surface = ellipsoid_at(offset)
    return Scene(model, framing(offset, max(ELLIPSOID_AXES), direction=(0.5, 0.3, 1.0)), surface)


@lru_cache(maxsize=None)
def _torus_model() -> SlimModel:
    m = shapes.torus(n_nodes=300, levels=1)
    return m.subset(m.is_leaf)


def _torus_moved_scene(offset) -> Scene:
    base = Scene(_torus_model(), framing((0, 0, 0), 1.4, direction=(0.3, 0.5, 1.0)))
    model = base.model.transformed(1.0, np.asarray(offset, dtype=np.float64))
    return Scene(model, _moved_camera(base.camera, offset), reference=base)


def _sheets_scene(from_positive: bool, cull: bool = True) -> Scene:
    model, surface = sheets_model()
    sign = 1.0 if from_positive else -1.0
    cam = Camera(eye=(3.0 * sign, 0.25, 0.15), target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), fov_y_deg=40,
                 near=0.1, far=10.0, width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface, RenderOptions(backface_culling=cull))


def _tiny_zoom_scene() -> Scene:
    model, surface, p, tiny_r = _tiny_neighbours_model()
    # Zoomed so the tiny nodes are ~10 pixels across; errors in their radius.
    eye = p * (1 + 12 * tiny_r)
    cam = Camera(eye=tuple(eye), target=tuple(p), up=(0.0, 1.0, 0.0), fov_y_deg=30, near=tiny_r, far=1.0,
                 width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface, scale=tiny_r)


def _tiny_whole_scene() -> Scene:
    model, surface, _, _ = _tiny_neighbours_model()
    return Scene(model, framing((0, 0, 0), 1.0), surface)


def _overlap_scene() -> Scene:
    # ~200 supports over every surface point: radius 0.75 on 1500 nodes.
    base = unit_sphere(1500)
    model = quadric_nodes(QuadricSurface.sphere((0, 0, 0), 1.0), base.centers, 0.75)
    return Scene(model, framing((0, 0, 0), 1.0, size=48), QuadricSurface.sphere((0, 0, 0), 1.0))


def _rim_plane_scene(eps: float) -> Scene:
    """One plane node whose plane z = (1 - eps) r cuts its support in a
    disc of radius ~ r sqrt(2 eps), where w <= (2 eps)^2."""
    r = 1.0
    coeffs = np.zeros((1, N_MONOMIALS))
    coeffs[0, 3], coeffs[0, 0] = 1.0, -(1.0 - eps)
    model = SlimModel(np.zeros((1, 3)), [r], [1], coeffs).validate()
    disc = r * math.sqrt(2 * eps) if eps > 0 else 0.01 * r
    cam = Camera("orthographic", eye=(0.3 * disc, 0.1 * disc, 3.0), target=(0.3 * disc, 0.1 * disc, 0.0),
                 ortho_height=3 * disc, near=0.1, far=10.0, width=IMAGE + 1, height=IMAGE + 1)
    return Scene(model, cam, QuadricSurface.plane((0, 0, 1), (0, 0, r * (1 - eps))), scale=r)


def _inside_supports_scene() -> Scene:
    model, surface = sphere_at()
    # Just outside the surface, inside the supports of the nodes around it.
    n = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    cam = Camera(eye=tuple(1.08 * n), target=tuple(0.2 * n + np.array([0.3, 0.1, 0.0])), up=(0.0, 1.0, 0.0),
                 fov_y_deg=80, near=1e-3, far=10.0, width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface)


def _inside_solid_scene(cull: bool) -> Scene:
    model, surface = sphere_at()
    cam = Camera(eye=(0.1, 0.2, 0.3), target=(0.4, -0.1, 1.0), fov_y_deg=70, near=1e-3, far=10.0,
                 width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface, RenderOptions(backface_culling=cull))


def _near_cut_scene(projection: str, cull: bool) -> Scene:
    model, surface = sphere_at()
    cam = Camera(projection, eye=(0.2, 0.1, 1.6), target=(0.0, 0.0, 0.0), fov_y_deg=60, ortho_height=2.4,
                 near=0.75, far=4.0, width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface, RenderOptions(backface_culling=cull))


def _clip_range_scene(projection: str, near: float, far: float, distance: float = 3.0, scale: float = 1.0) -> Scene:
    """The sphere of radius `scale` seen from `distance` radii (fov or
    orthographic height framing it) with the clip range [near, far]."""
    model, surface = sphere_at(scale=scale)
    d = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])
    cam = Camera(projection, eye=tuple(distance * scale * d), target=(0.0, 0.0, 0.0), fov_y_deg=2 * math.degrees(
        math.atan(1.1 / distance)), ortho_height=2.3 * scale, near=near, far=far, width=IMAGE, height=IMAGE)
    return Scene(model, cam, surface)


# Measured reference errors are ~1e-15 of the diagonal and ~1e-13 degrees
# at the origin and grow with the distance from it (the centres' float64
# rounding): ~3e-10 / 4e-7 degrees at 1e7 (docs/STABILITY.md).
CPU_EXACT = Bound(depth=1e-9, depth_fraction=0.99, normal_deg=1e-6, normal_fraction=0.99)
CPU_FAR = Bound(depth=1e-8, depth_fraction=0.99, normal_deg=1e-5, normal_fraction=0.99)


def _render_scenes() -> list[tuple[str, str, SceneFn, Bound, Bound | None]]:
    out = []
    add = out.append
    for degree in (1, 2, 3):
        add((f"plane stored at degree {degree}",
             f"tilted plane of degree-{degree} nodes (terms past degree 1 exactly 0)",
             lambda degree=degree: _plane_scene(degree), CPU_EXACT, GPU_BOUND))
    add(("nearly planar quadric 1e-8", "quadratic part 1e-8 of the linear part in every node",
         _nearly_planar_scene, CPU_EXACT, GPU_BOUND))
    add(("rays parallel to a plane", "eye 0.05 above a plane, middle row exactly parallel (d.n = 0), grazing rows",
         lambda: _parallel_scene(0.05), CPU_EXACT, GPU_BOUND))
    add(("rays in a plane", "eye on the plane: every ray starts on it, the middle row lies in it",
         lambda: _parallel_scene(0.0), Bound(min_covered=0, max_covered=0), Bound(min_covered=0, max_covered=0)))
    add(("orthographic rays parallel to a plane", "all rays parallel to the plane, the middle row in it",
         lambda: _parallel_scene(0.0, "orthographic"), Bound(min_covered=0, max_covered=0),
         Bound(min_covered=0, max_covered=0)))
    add(("sphere silhouette (grazing rays)", "exact sphere, perspective, every silhouette pixel grazes",
         lambda: _sphere_scene(), CPU_EXACT, GPU_BOUND))
    for sign, label in ((True, "+x"), (False, "-x")):
        add((f"cubic with three roots, seen from {label}",
             "one cubic node x^3 part: planes x = -0.5, 0.1, 0.6 inside its support",
             lambda sign=sign: _sheets_scene(sign), CPU_EXACT, GPU_BOUND))
    add(("cubic with three roots, no culling", "the same from -x, back faces kept",
         lambda: _sheets_scene(False, cull=False), CPU_EXACT, GPU_BOUND))
    for scale in (1e-4, 1e4):
        add((f"sphere {2 * scale:g} across", f"exact sphere scaled by {scale:g}, camera framing it",
             lambda scale=scale: _sphere_scene(scale=scale), CPU_EXACT, GPU_BOUND))
    for dist in (1e3, 1e5, 1e7):
        off = (dist * 0.6, -dist * 0.48, dist * 0.64)
        far_bound = CPU_FAR if dist >= 1e7 else CPU_EXACT
        add((f"sphere {dist:g} from the origin", "in the file (centres moved, polynomials unchanged), camera near it",
             lambda off=off: _sphere_scene(off), far_bound, GPU_BOUND))
        add((f"ellipsoid {dist:g} from the origin", "exact ellipsoid moved in the file",
             lambda off=off: _ellipsoid_scene(off), far_bound, GPU_BOUND))
        add((f"torus {dist:g} from the origin", "fitted quadrics moved: same picture as at the origin",
             lambda off=off: _torus_moved_scene(off), far_bound, GPU_BOUND))
    add(("radius ratio 1e-6, zoomed", "40 nodes 1e-6 the size of their neighbours; errors in the small radius",
         _tiny_zoom_scene, CPU_EXACT, GPU_BOUND))
    add(("radius ratio 1e-6, whole model", "the same model framed whole",
         _tiny_whole_scene, CPU_EXACT, GPU_BOUND))
    add(("hundreds of overlapping supports", "1500 exact nodes of radius 0.75 on the unit sphere",
         _overlap_scene, Bound(depth=1e-9, depth_fraction=0.99, normal_deg=1e-6, normal_fraction=0.99,
                               checks=(Check("blend_per_pixel", ">=", 100),)), GPU_BOUND))
    # Where w is ~1e-30 whether a pixel is covered is rounding: hits must be
    # exact, and most of the disc covered; the GPU's float32 1 - rho^2 is 0
    # there (a miss), which is all it may do besides being exact.
    for eps in (1e-9, 1e-15):
        add((f"weights near 0 (rim plane, eps {eps:g})",
             "a plane cutting its support in a tiny disc: w <= (2 eps)^2 there, 0 on the rim",
             lambda eps=eps: _rim_plane_scene(eps),
             Bound(depth=1e-9, depth_fraction=0.95, normal_deg=1e-6, normal_fraction=0.95,
                   checks=(Check("depth_worst", "<=", 1e-12), Check("weight_min", "<=", 16 * eps ** 2))),
             Bound(min_covered=0, checks=(Check("extra_hits", "==", 0),))))
    add(("weight sum 0 (plane on the rim)", "the plane touches its support only on the rim: w = 0, a miss",
         lambda: _rim_plane_scene(0.0), Bound(min_covered=0, max_covered=0), Bound(min_covered=0, max_covered=0)))
    add(("camera inside support spheres", "eye 0.08 above an exact sphere, inside its nodes' supports",
         _inside_supports_scene, CPU_EXACT, GPU_BOUND))
    add(("camera inside the solid, culling", "every root exits the solid: all culled",
         lambda: _inside_solid_scene(True), Bound(min_covered=0, max_covered=0),
         Bound(min_covered=0, max_covered=0)))
    add(("camera inside the solid, no culling", "the inner side of the sphere",
         lambda: _inside_solid_scene(False), CPU_EXACT, GPU_BOUND))
    for projection in ("perspective", "orthographic"):
        for cull in (True, False):
            add((f"near plane cuts the surface, {projection}{'' if cull else ', no culling'}",
                 "the near plane crosses the sphere",
                 lambda projection=projection, cull=cull: _near_cut_scene(projection, cull), CPU_EXACT, GPU_BOUND))
    # far / near = 1e17 does not survive a float64 4x4 projection matrix
    # (orthographic near comes back as 0): the GPU, which only gets the
    # matrix, must refuse it cleanly; the reference takes the camera's.
    not_in_matrix = Bound(error="projection matrix gives near")
    for projection, near, far, gpu in (("orthographic", 1e-3, 1e14, not_in_matrix),
                                       ("orthographic", 1e-6, 1e9, GPU_BOUND),
                                       ("perspective", 1e-4, 1e13, GPU_BOUND),
                                       ("perspective", 1e-6, 1e9, GPU_BOUND)):
        add((f"{projection} clip range {near:g}..{far:g}", "huge far/near ratio, sphere 3 radii away",
             lambda p=projection, n=near, f=far: _clip_range_scene(p, n, f), CPU_EXACT, gpu))
    # Blender's orthographic viewport clips from -clip_end/2: the viewport
    # moves the eye ~500 back (viewport.positive_near).
    add(("orthographic eye 5000 radii away", "a 0.1-unit sphere, orthographic rays from 500 units, far 1e4",
         lambda: _clip_range_scene("orthographic", 1.0, 1e4, distance=5e3, scale=0.1), CPU_EXACT, GPU_BOUND))
    add(("perspective eye 5000 radii away", "a 0.1-unit sphere from 500 units with a 0.025 degree field",
         lambda: _clip_range_scene("perspective", 1.0, 1e4, distance=5e3, scale=0.1), CPU_EXACT, GPU_BOUND))
    add(("orthographic eye 1e4 away", "orthographic rays start 1e4 from a unit sphere, far 1e9",
         lambda: _clip_range_scene("orthographic", 1.0, 1e9, distance=1e4), CPU_EXACT, GPU_BOUND))
    return out


def gpu_controls() -> dict[str, tuple[str, SceneFn]]:
    """The control scene (label, builder) of every GPU case whose picture
    may rightly be empty (gpu.py, CONTROL_CHECKS)."""
    rim = ("the same node, its plane at half the radius", lambda: _rim_plane_scene(0.5))
    above = ("a plane of the same grid seen from above (the degree-1 case)", lambda: _plane_scene(1))
    return {"weights near 0 (rim plane, eps 1e-09)": rim, "weights near 0 (rim plane, eps 1e-15)": rim,
            "weight sum 0 (plane on the rim)": rim, "rays in a plane": above,
            "orthographic rays parallel to a plane": above,
            "camera inside the solid, culling": ("the same camera without culling",
                                                 lambda: _inside_solid_scene(False))}
