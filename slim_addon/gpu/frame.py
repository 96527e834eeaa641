"""Per-frame uniforms of the GPU passes, prepared in float64 (pure numpy).

Inputs are the caller's model-view matrix (model -> view, e.g. Blender's
`view_matrix @ object.matrix_world`, any invertible affine map, non-uniform
scale included) and an OpenGL perspective or orthographic projection
(Blender's `window_matrix`, `Camera.projection_matrix()`). Everything is
re-expressed relative to the model's anchor (node_textures.py) before the
float32 cast, so the shaders only see O(model size) numbers.

Rays are derived from the inverse of projection @ model-view: for NDC
(x, y) the model-space origin and direction are affine in (x, y), which
is what the vertex shader interpolates across each quad. Depth is the
distance along the viewing direction (view -z), as everywhere in the
project; with an identity object transform it is Camera.depth_of.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.defaults import BASE_COLOR, SHADING
from ..core.errors import SlimInputError
from ..core.render.options import KAPPA, SHADING_MODES
from ..core.render.solid_light import SolidLighting
from ..core.render import clip_region
from .contract import CLIP_PLANES, FRAME_FIELDS  # the members of struct SlimFrame, in order
# Rectangles grow by this many pixels on every side, so float32 rounding in
# the bound never drops a pixel whose ray grazes the support.
BOUND_MARGIN_PX = 0.01


@dataclass
class FrameGeometry:
    """The camera of one frame in model coordinates relative to the anchor."""

    model_view: np.ndarray  # (4, 4) model (relative to the anchor) -> view
    projection: np.ndarray  # (4, 4)
    perspective: bool
    near: float
    far: float
    eye: np.ndarray  # (3,) eye (orthographic: camera position on the eye plane)
    ray_org: np.ndarray  # (3, 3) rows: origin at NDC 0, d/dx, d/dy
    ray_dir: np.ndarray  # (3, 3) rows: unnormalized direction at NDC 0, d/dx, d/dy
    cam_dir: np.ndarray  # (3, 3) the same directions in camera space
    depth_row: np.ndarray  # (4,) view depth of a model point = depth_row . (x, 1)
    anchor: np.ndarray  # (3,) the model point that is the origin here

    def rays(self, ndc_x: np.ndarray, ndc_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Model-space (relative to the anchor) origins and unit directions."""
        x = np.asarray(ndc_x, dtype=np.float64)[..., None]
        y = np.asarray(ndc_y, dtype=np.float64)[..., None]
        o = self.ray_org[0] + x * self.ray_org[1] + y * self.ray_org[2]
        d = self.ray_dir[0] + x * self.ray_dir[1] + y * self.ray_dir[2]
        return o, d / np.linalg.norm(d, axis=-1, keepdims=True)


def _matrix(name: str, value) -> np.ndarray:
    try:
        m = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise SlimInputError(f"{name} must be a 4x4 matrix of numbers") from None
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise SlimInputError(f"{name} must be a finite 4x4 matrix, got shape {m.shape}")
    return m


def _dehomogenize(v: np.ndarray) -> np.ndarray:
    # w = 0: a point at infinity (the far plane of a matrix whose far / near
    # is beyond 1 / eps), which the callers treat as an infinite far.
    with np.errstate(divide="ignore", invalid="ignore"):
        return v[:3] / v[3]


def frame_geometry(model_view, projection, anchor) -> FrameGeometry:
    mv = _matrix("view matrix", model_view)
    proj = _matrix("projection matrix", projection)
    if not np.allclose(mv[3], (0, 0, 0, 1)):
        raise SlimInputError("view matrix must be affine (last row 0 0 0 1)")
    if abs(np.linalg.det(mv[:3, :3])) < 1e-300:
        raise SlimInputError("view matrix is singular")
    perspective = abs(proj[3, 3]) < 1e-12 * np.abs(proj).max()
    expected_w = np.array([0, 0, proj[3, 2], 0]) if perspective else np.array([0, 0, 0, proj[3, 3]])
    if not np.allclose(proj[3], expected_w) or proj[3, 2 if perspective else 3] == 0 or proj[0, 1] or proj[1, 0]:
        raise SlimInputError("projection matrix must be an OpenGL perspective or orthographic projection")

    translate = np.eye(4)
    translate[:3, 3] = np.asarray(anchor, dtype=np.float64)
    mv_rel = mv @ translate
    inv_mv = np.linalg.inv(mv_rel)
    inv_proj = np.linalg.inv(proj)

    def unproject(x, y, z):
        return _dehomogenize(inv_proj @ np.array([x, y, z, 1.0]))

    near_pts = np.array([unproject(x, y, -1.0) for x, y in ((0, 0), (1, 0), (0, 1), (1, 1))])
    near = -near_pts[0, 2]
    far = -unproject(0.0, 0.0, 1.0)[2]
    if not (0 < near < far):
        raise SlimInputError(f"projection matrix gives near {near} and far {far}: need 0 < near < far")
    affine = np.array([near_pts[0], near_pts[1] - near_pts[0], near_pts[2] - near_pts[0]])
    if not np.allclose(near_pts[3], affine[0] + affine[1] + affine[2], rtol=1e-9, atol=1e-12 * far):
        raise SlimInputError("projection matrix does not map the near plane affinely")

    linear = inv_mv[:3, :3]
    if perspective:
        cam_dir = affine.copy()  # rays from the camera-space origin through the near plane
        eye = inv_mv[:3, 3].copy()
        ray_org = np.array([eye, np.zeros(3), np.zeros(3)])
    else:
        view_dir = unproject(0.0, 0.0, 1.0) - near_pts[0]
        cam_dir = np.array([view_dir, np.zeros(3), np.zeros(3)])
        cam_org = affine.copy()
        cam_org[0, 2] = 0.0  # orthographic rays start on the plane through the eye
        cam_org[1:, 2] = 0.0
        eye = inv_mv[:3, 3].copy()
        ray_org = np.array([linear @ cam_org[0] + inv_mv[:3, 3], linear @ cam_org[1], linear @ cam_org[2]])
    scale = 1.0 / np.linalg.norm(cam_dir[0])
    cam_dir = cam_dir * scale
    ray_dir = (linear @ cam_dir.T).T
    ray_dir = ray_dir / np.linalg.norm(ray_dir[0])
    depth_row = -mv_rel[2].copy()
    return FrameGeometry(mv_rel, proj, bool(perspective), float(near), float(far), eye, ray_org, ray_dir,
                         cam_dir, depth_row, np.asarray(anchor, dtype=np.float64).copy())


def depth_range(geom: FrameGeometry, box_lo: np.ndarray, box_hi: np.ndarray) -> tuple[float, float]:
    """Depth interval of the model's box, clipped to [near, far]: the pass-1
    depth buffer stores depth linearly over it (uniform precision)."""
    corners = np.array([[x, y, z, 1.0] for x in (box_lo[0], box_hi[0])
                        for y in (box_lo[1], box_hi[1]) for z in (box_lo[2], box_hi[2])])
    depths = corners @ geom.depth_row
    lo = max(float(depths.min()), geom.near)
    hi = min(float(depths.max()), geom.far)
    if not hi > lo:
        lo, hi = geom.near, geom.far
    pad = 1e-3 * (hi - lo)
    return lo - pad, hi + pad


def _solid_rows(solid: SolidLighting | None) -> dict:
    rows = {}
    for i in range(4):
        on = solid is not None
        rows[f"solid_light{i}"] = [*solid.directions[i], solid.smooth[i]] if on else [0.0] * 4
        rows[f"solid_diffuse{i}"] = [*solid.diffuse[i], 0.0] if on else [0.0] * 4
        rows[f"solid_specular{i}"] = [*solid.specular[i], 0.0] if on else [0.0] * 4
    if solid is None:
        rows["solid_ambient"] = rows["solid_material"] = [0.0] * 4
    else:
        rows["solid_ambient"] = [*solid.ambient, 1.0 if solid.use_specular else 0.0]
        rows["solid_material"] = [solid.packed_roughness, solid.packed_metallic, 0.0, 0.0]
    return rows


def _clip_rows(planes: np.ndarray | None, anchor: np.ndarray) -> dict:
    """Planes re-expressed relative to the anchor: n.(x_rel + anchor) + w."""
    count = 0 if planes is None else len(planes)
    rows = {"clip_region": [count, 0.0, 0.0, 0.0]}
    for i in range(CLIP_PLANES):
        if i < count:
            n, w = planes[i, :3], planes[i, 3]
            rows[f"clip_plane{i}"] = [*n, w + float(n @ anchor)]
        else:
            rows[f"clip_plane{i}"] = [0.0, 0.0, 0.0, 1.0]
    return rows


def frame_uniforms(geom: FrameGeometry, width: int, height: int, box_lo: np.ndarray, box_hi: np.ndarray,
                   nodes_per_row: int, index_width: int, instance_count: int, shading: str = SHADING,
                   base_color=BASE_COLOR, rect=None, scene_depth: bool = False,
                   solid: SolidLighting | None = None, clip_planes=None) -> np.ndarray:
    """The SlimFrame uniform block as (len(FRAME_FIELDS), 4) float32.
    rect: the pixels the frame covers, (x, y, width, height) from the
    bottom left (default the whole width x height). scene_depth: pass 1
    rejects fragments whose support starts behind the scene's depth (read
    from scene_depth_tex, window depth under this projection). solid: the
    studio light of "solid" shading (zeros in the other modes). clip_planes:
    the clipping region in model coordinates (clip_region.as_planes rows),
    or None."""
    if shading not in SHADING_MODES:
        raise SlimInputError(f"shading must be one of {SHADING_MODES}, got {shading!r}")
    mv = geom.model_view
    mvp = geom.projection @ mv
    rows = {f"mvp_row{i}": mvp[i] for i in range(4)}
    rows["view_row0"], rows["view_row1"], rows["depth_row"] = mv[0], mv[1], geom.depth_row

    def vec3_rows(prefix, m):
        for suffix, v in zip(("0", "x", "y"), m):
            rows[prefix + suffix] = np.append(v, 0.0)

    # Rays start where the frame's depth range starts (just in front of the
    # model), not at the eye: t, p - o and the local ray origins then stay
    # O(model size) in float32 however far away the eye is (orthographic
    # viewports put it about clip_end / 2 back). Every origin row has depth
    # 0 and every direction the same depth per unit t, so the start is affine.
    d_lo, d_hi = depth_range(geom, box_lo, box_hi)
    start = d_lo / float(geom.depth_row[:3] @ geom.ray_dir[0])
    vec3_rows("ray_org", geom.ray_org + start * geom.ray_dir)
    vec3_rows("ray_dir", geom.ray_dir)
    vec3_rows("cam_dir", geom.cam_dir)
    normal = np.linalg.inv(mv[:3, :3]).T
    for i in range(3):
        rows[f"normal_row{i}"] = np.append(normal[i], 0.0)
    rows["eye"] = np.append(geom.eye, 1.0 if geom.perspective else 0.0)
    r0, r1, r3 = mvp[0, :3], mvp[1, :3], mvp[3, :3]
    rows["gram"] = [r3 @ r3, r0 @ r3, r1 @ r3, np.linalg.norm(geom.depth_row[:3])]
    sigma_max = np.linalg.svd(mv[:3, :3], compute_uv=False)[0]
    rows["bound_cross"] = [np.sum(np.cross(r0, r3) ** 2), np.sum(np.cross(r1, r3) ** 2), sigma_max, 0.0]
    p = geom.projection
    if geom.perspective:
        rows["proj"] = [p[0, 0], p[0, 2], p[1, 1], p[1, 2]]
    else:
        rows["proj"] = [p[0, 0], p[0, 3], p[1, 1], p[1, 3]]
    rows["clip"] = [geom.near, geom.far, d_lo, 1.0 / (d_hi - d_lo)]
    rows["viewport"] = [width, height, 2.0 * BOUND_MARGIN_PX / width, 2.0 * BOUND_MARGIN_PX / height]
    rows["rect"] = (0, 0, width, height) if rect is None else tuple(rect)
    rows["scene"] = [p[2, 2], p[2, 3], 1.0 if geom.perspective else 0.0, 1.0 if scene_depth else 0.0]
    rows["counts"] = [nodes_per_row, index_width, KAPPA, instance_count]
    rows["shading"] = [SHADING_MODES.index(shading), 0.0, 0.0, 0.0]
    rows["base_color"] = [*np.asarray(base_color, dtype=np.float64)[:3], 1.0]
    rows.update(_solid_rows(solid if shading == "solid" else None))
    rows.update(_clip_rows(clip_region.as_planes(clip_planes), geom.anchor))
    if set(rows) != set(FRAME_FIELDS):
        raise AssertionError(f"frame rows {sorted(set(rows) ^ set(FRAME_FIELDS))} disagree with the contract")
    out = np.array([np.asarray(rows[name], dtype=np.float64) for name in FRAME_FIELDS])
    return out.astype(np.float32)


def median_node_pixels(geom, median_radius: float, height: int) -> float:
    """Rough on-screen diameter (pixels) of a median drawn node seen at the
    anchor's depth; large (quads) when the anchor is not in front."""
    scale = np.linalg.svd(geom.model_view[:3, :3], compute_uv=False)[0]
    focal_px = abs(geom.projection[1, 1]) * 0.5 * height
    if not geom.perspective:
        return 2.0 * median_radius * scale * focal_px
    depth = float(geom.depth_row[3])  # the anchor is the origin of the relative frame
    if depth <= geom.near:
        return float("inf")
    return 2.0 * median_radius * scale * focal_px / depth
