"""Pinhole and orthographic cameras in model units (OpenGL conventions).

The camera looks down its local -z axis; view_matrix() maps model to camera
coordinates, projection_matrix() camera to clip space (NDC z in [-1, 1]).
Image row 0 is the TOP of the image; pixel (row i, column j) is sampled at
its centre.  "Depth" everywhere in this project is the distance along the
viewing direction (camera -z), not along the ray.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, asdict

import numpy as np

from ..errors import SlimInputError
from .clip_region import as_planes

PROJECTIONS = ("perspective", "orthographic")


@dataclass
class Camera:
    projection: str = "perspective"
    eye: tuple[float, float, float] = (0.0, 0.0, 5.0)
    target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)
    fov_y_deg: float = 40.0
    ortho_height: float = 2.0
    near: float = 0.1
    far: float = 100.0
    width: int = 512
    height: int = 512
    # The clipping region (clip_region.py; Blender's Alt+B): rows (a, b, c, d)
    # keeping a x + b y + c z + d >= 0, stored with unit normals; None: none.
    clip_planes: tuple[tuple[float, float, float, float], ...] | None = None

    def __post_init__(self) -> None:
        if self.projection not in PROJECTIONS:
            raise SlimInputError(f"camera projection must be one of {PROJECTIONS}, got {self.projection!r}")
        for name in ("eye", "target", "up"):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if v.shape != (3,) or not np.all(np.isfinite(v)):
                raise SlimInputError(f"camera '{name}' must be three finite numbers, got {getattr(self, name)!r}")
            setattr(self, name, tuple(float(x) for x in v))
        for name in ("fov_y_deg", "ortho_height", "near", "far"):
            val = float(getattr(self, name))
            if not math.isfinite(val) or val <= 0:
                raise SlimInputError(f"camera '{name}' must be a finite number > 0, got {getattr(self, name)!r}")
            setattr(self, name, val)
        if not self.fov_y_deg < 180:
            raise SlimInputError(f"camera 'fov_y_deg' must be < 180, got {self.fov_y_deg}")
        if not self.far > self.near:
            raise SlimInputError(f"camera 'far' ({self.far}) must be greater than 'near' ({self.near})")
        self.width, self.height = int(self.width), int(self.height)
        if not (1 <= self.width <= 16384 and 1 <= self.height <= 16384):
            raise SlimInputError(f"image size must be 1..16384 pixels a side, got {self.width}x{self.height}")
        planes = as_planes(self.clip_planes)
        self.clip_planes = None if planes is None else tuple(tuple(float(v) for v in row) for row in planes)
        f = np.subtract(self.target, self.eye)
        if np.linalg.norm(f) == 0:
            raise SlimInputError("camera 'eye' and 'target' must differ")
        if np.linalg.norm(np.cross(f, self.up)) <= 1e-12 * np.linalg.norm(f) * np.linalg.norm(self.up):
            raise SlimInputError("camera 'up' must not be parallel to the viewing direction")

    @property
    def region_planes(self) -> np.ndarray | None:
        """The clipping region as a (k, 4) array, or None."""
        return None if self.clip_planes is None else np.array(self.clip_planes, dtype=np.float64)

    # ----------------------------------------------------------------- basis
    @property
    def is_perspective(self) -> bool:
        return self.projection == "perspective"

    @property
    def aspect(self) -> float:
        return self.width / self.height

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Unit (right, true_up, forward) in model coordinates."""
        eye = np.array(self.eye)
        fwd = np.array(self.target) - eye
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, np.array(self.up))
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        return right, up, fwd

    def view_matrix(self) -> np.ndarray:
        right, up, fwd = self.basis()
        eye = np.array(self.eye)
        m = np.eye(4)
        m[0, :3], m[1, :3], m[2, :3] = right, up, -fwd
        m[:3, 3] = -m[:3, :3] @ eye
        return m

    def projection_matrix(self) -> np.ndarray:
        n, f = self.near, self.far
        p = np.zeros((4, 4))
        if self.is_perspective:
            t = 1.0 / math.tan(math.radians(self.fov_y_deg) / 2)
            p[0, 0], p[1, 1] = t / self.aspect, t
            p[2, 2], p[2, 3] = -(f + n) / (f - n), -2 * f * n / (f - n)
            p[3, 2] = -1.0
        else:
            h = self.ortho_height / 2
            p[0, 0], p[1, 1] = 1.0 / (h * self.aspect), 1.0 / h
            p[2, 2], p[2, 3] = -2.0 / (f - n), -(f + n) / (f - n)
            p[3, 3] = 1.0
        return p

    # ------------------------------------------------------------------ rays
    def pixel_ndc(self) -> tuple[np.ndarray, np.ndarray]:
        """NDC x (H, W) and y (H, W) of pixel centres, row 0 at the top."""
        j = (np.arange(self.width) + 0.5) / self.width * 2 - 1
        i = 1 - (np.arange(self.height) + 0.5) / self.height * 2
        return np.meshgrid(j, i)

    def rays_for_ndc(self, nx: np.ndarray, ny: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions (..., 3) in model coordinates for
        NDC positions.  Perspective rays start at the eye; orthographic rays
        start on the plane through the eye."""
        right, up, fwd = self.basis()
        eye = np.array(self.eye)
        nx = np.asarray(nx, dtype=np.float64)[..., None]
        ny = np.asarray(ny, dtype=np.float64)[..., None]
        if self.is_perspective:
            t = math.tan(math.radians(self.fov_y_deg) / 2)
            d = fwd + nx * (t * self.aspect) * right + ny * t * up
            d /= np.linalg.norm(d, axis=-1, keepdims=True)
            o = np.broadcast_to(eye, d.shape).copy()
        else:
            h = self.ortho_height / 2
            o = eye + nx * (h * self.aspect) * right + ny * h * up
            d = np.broadcast_to(fwd, o.shape).copy()
        return o, d

    def pixel_rays(self) -> tuple[np.ndarray, np.ndarray]:
        """(H, W, 3) origins and unit directions for every pixel centre."""
        return self.rays_for_ndc(*self.pixel_ndc())

    def depth_of(self, points: np.ndarray) -> np.ndarray:
        """Distance along the viewing direction of model-space points."""
        _, _, fwd = self.basis()
        return (np.asarray(points, dtype=np.float64) - np.array(self.eye)) @ fwd

    # -------------------------------------------------------------- framing
    @classmethod
    def framing(cls, center, radius: float, width: int = 512, height: int = 512,
                projection: str = "perspective", direction=(0.35, 0.25, 1.0),
                up=(0.0, 1.0, 0.0), fov_y_deg: float = 35.0) -> "Camera":
        """A camera that frames a bounding sphere, looking along -direction."""
        center = np.asarray(center, dtype=np.float64)
        radius = float(radius) if radius > 0 else 1.0
        d = np.asarray(direction, dtype=np.float64)
        d = d / np.linalg.norm(d)
        half = math.radians(fov_y_deg) / 2
        fit = min(half, math.atan(math.tan(half) * width / height))
        dist = radius / math.sin(fit) * 1.05
        eye = center + d * dist
        up_v = np.asarray(up, dtype=np.float64)
        if np.linalg.norm(np.cross(d, up_v)) < 1e-6:
            up_v = np.array([0.0, 0.0, 1.0])
        h = 2.1 * radius * max(1.0, height / width)
        return cls(projection, tuple(eye), tuple(center), tuple(up_v), fov_y_deg, h,
                   near=max(dist - 1.5 * radius, dist * 1e-3), far=dist + 1.5 * radius,
                   width=width, height=height)

    # ----------------------------------------------------------------- JSON
    def to_json(self) -> dict:
        out = asdict(self)
        out.pop("width"), out.pop("height")
        if out["clip_planes"] is None:
            out.pop("clip_planes")
        else:
            out["clip_planes"] = [list(row) for row in out["clip_planes"]]
        return out

    @classmethod
    def from_json(cls, data: dict, width: int = 512, height: int = 512) -> "Camera":
        if not isinstance(data, dict):
            raise SlimInputError("camera JSON must be an object")
        known = {"projection", "eye", "target", "up", "fov_y_deg", "ortho_height", "near", "far", "clip_planes"}
        unknown = set(data) - known - {"width", "height"}
        if unknown:
            raise SlimInputError(f"camera JSON has unknown keys: {sorted(unknown)}")
        kw = {k: data[k] for k in known if k in data}
        try:
            return cls(**kw, width=width, height=height)
        except (TypeError, ValueError) as exc:
            raise SlimInputError(f"bad camera JSON: {exc}") from None

    @classmethod
    def load(cls, path: str, width: int = 512, height: int = 512) -> "Camera":
        try:
            with open(path, encoding="utf-8") as fh:
                data = json.load(fh)
        except OSError as exc:
            raise SlimInputError(f"cannot read camera file {path}: {exc.strerror}") from None
        except json.JSONDecodeError as exc:
            raise SlimInputError(f"camera file {path} is not valid JSON: {exc}") from None
        return cls.from_json(data, width, height)
