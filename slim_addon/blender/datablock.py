"""The SLIM data block: a SlimModel stored in a loose-vertex Blender mesh.

Layout (`LAYOUT_VERSION` 2) of a carrier mesh with N nodes and a render
mesh of V vertices:

- N + 2 + V vertices.  Vertex i < N is node i, placed at the node centre
  (float32, for display, snapping and Geometry Nodes).  Vertices N and N + 1
  are the corners of the leaves' support-sphere box, so that Blender's
  bounds (selection, outline, frame selected, the 'BOUNDS' display) enclose
  the whole surface.  The V last vertices and all the faces (triangles,
  smooth shaded) are the render geometry (blender/render_geometry.py): what
  Cycles, EEVEE and Workbench render, ordinary mesh data that needs no
  add-on to render.  V is 0 until it is generated and after every write of
  the SLIM data.  Layout 1 (no render rows) still loads.
- Exact float64 node arrays as POINT attributes of type INT32_2D holding the
  raw bits of each float64 (Blender's float attributes are float32):
  `slim_cx`, `slim_cy`, `slim_cz`, `slim_radius`, `slim_error`,
  `slim_k00` ... `slim_k19` (the 20 coefficients), plus INT attributes
  `slim_degree` and `slim_parent`.  The corner rows hold zeros.
- Node colours, only for a model that has them (model.colors): exact
  float64 linear RGB as three more INT32_2D bit attributes `slim_cr`,
  `slim_cg`, `slim_cb`, and `slim_color`, a FLOAT_COLOR POINT attribute (the
  mesh's active and render colour attribute) holding the node colours on the
  node rows, zeros on the corners and the render mesh's blended vertex
  colours on the render rows: what Workbench's Attribute colour mode and a
  material's Color Attribute node show.  A mesh without them is a model
  without colours, as before (no layout change: layouts 1 and 2 read).
- Custom properties on the mesh: `slim_layout`, `slim_node_count`,
  `slim_oriented`, `slim_metadata` (JSON text), `slim_version` (bumped on
  every write so caches keyed by it see new content), `slim_render_vertices`
  (V) and `slim_render_key` (what the render rows were generated from:
  slim_version and resolution; "" when there are none), plus the render
  mesh's `slim_render_error` (model units) and `slim_render_seconds`.
  The node attributes span the render rows too (zeros there): Blender
  stores a POINT attribute for every vertex, 184 bytes per render vertex
  (224 with node colours).

Attributes and ID properties save, undo, duplicate, append and link with the
mesh for free.  The object displays as 'TEXTURED' like any mesh once the
render rows exist (managed_display): Blender draws, picks and outlines
them, and the exact GPU preview is composited over them; until then as
'BOUNDS', since Blender draws a vertex-only mesh's points.
"""

from __future__ import annotations

import json

import bpy
import numpy as np

from ..core.errors import SlimFormatError, SlimValidationError
from ..core.model import SlimModel
from ..core.model.polynomial import N_MONOMIALS
from ..gpu.transforms import model_in_world

LAYOUT_VERSION = 2
READABLE_LAYOUTS = (1, 2)
N_CORNERS = 2

PROP_LAYOUT = "slim_layout"
PROP_NODES = "slim_node_count"
PROP_ORIENTED = "slim_oriented"
PROP_METADATA = "slim_metadata"
PROP_VERSION = "slim_version"
PROP_RENDER_VERTICES = "slim_render_vertices"
# On the object: the display the add-on last set (configure_display).
PROP_DISPLAY = "slim_display"
PROP_RENDER_KEY = "slim_render_key"
PROP_RENDER_ERROR = "slim_render_error"
PROP_RENDER_SECONDS = "slim_render_seconds"
RENDER_PROPS = (PROP_RENDER_KEY, PROP_RENDER_ERROR, PROP_RENDER_SECONDS)

CENTER_ATTRS = ("slim_cx", "slim_cy", "slim_cz")
COEFF_ATTRS = tuple(f"slim_k{i:02d}" for i in range(N_MONOMIALS))
FLOAT64_ATTRS = CENTER_ATTRS + ("slim_radius", "slim_error") + COEFF_ATTRS
INT_ATTRS = ("slim_degree", "slim_parent")
COLOR_ATTRS = ("slim_cr", "slim_cg", "slim_cb")  # exact node colours (float64 bits), optional
RENDER_COLOR_ATTR = "slim_color"  # FLOAT_COLOR on POINT: node and render-vertex colours, for display
OWN_ATTRS = FLOAT64_ATTRS + INT_ATTRS + COLOR_ATTRS + (RENDER_COLOR_ATTR,)


# --------------------------------------------------------------- predicates
def is_slim_mesh(mesh) -> bool:
    """True for a mesh that claims to carry SLIM data (it may still be corrupt)."""
    return isinstance(mesh, bpy.types.Mesh) and PROP_LAYOUT in mesh


def is_slim_object(obj) -> bool:
    return obj is not None and obj.type == 'MESH' and is_slim_mesh(obj.data)


def stored_node_count(obj) -> int:
    """Node count from the mesh's own property (0 for other objects); cheap,
    no array is read.  A corrupt block still reports its claimed count."""
    if not is_slim_object(obj):
        return 0
    try:
        return max(int(obj.data.get(PROP_NODES, 0)), 0)
    except (TypeError, ValueError):
        return 0


def data_version(mesh) -> int:
    try:
        return int(mesh.get(PROP_VERSION, 0))
    except (TypeError, ValueError):
        return 0


def render_vertex_count(mesh) -> int:
    """V, the render rows after the nodes and corners (0 for layout 1)."""
    try:
        return max(int(mesh.get(PROP_RENDER_VERTICES, 0)), 0)
    except (TypeError, ValueError):
        return 0


def render_key(mesh) -> str:
    """What the render rows were generated from ("" when there are none)."""
    key = mesh.get(PROP_RENDER_KEY, "")
    return key if isinstance(key, str) and render_vertex_count(mesh) else ""


def fit_metadata(mesh) -> dict:
    """The fit's own figures stored with the data (tolerance, outliers,
    worst_leaf, ...), {} when absent or unreadable: for display only."""
    try:
        fit = json.loads(mesh.get(PROP_METADATA, "{}")).get("fit", {})
    except (AttributeError, TypeError, ValueError):
        return {}
    return fit if isinstance(fit, dict) else {}


# ------------------------------------------------------------------ writing
def write_model_to_mesh(mesh, model: SlimModel) -> None:
    """Replace the mesh's geometry and SLIM arrays with `model` (validated)."""
    model.validate()
    n = model.node_count
    positions = carrier_positions(model).astype(np.float32)

    _remove_own_attributes(mesh)
    mesh.clear_geometry()
    mesh.vertices.add(n + N_CORNERS)
    mesh.vertices.foreach_set("co", positions.ravel())

    columns = _float64_columns(model)
    for name in FLOAT64_ATTRS + (COLOR_ATTRS if model.colors is not None else ()):
        padded = np.zeros(n + N_CORNERS, dtype=np.float64)
        padded[:n] = columns[name]
        attr = mesh.attributes.new(name, 'INT32_2D', 'POINT')
        attr.data.foreach_set("value", padded.view(np.int32))
    for name, values in (("slim_degree", model.degrees), ("slim_parent", model.parents)):
        padded = np.zeros(n + N_CORNERS, dtype=np.int32)
        padded[:n] = values
        attr = mesh.attributes.new(name, 'INT', 'POINT')
        attr.data.foreach_set("value", padded)
    if model.colors is not None:
        _write_display_colors(mesh, model.colors, n + N_CORNERS)

    mesh[PROP_LAYOUT] = LAYOUT_VERSION
    mesh[PROP_NODES] = n
    mesh[PROP_ORIENTED] = bool(model.oriented)
    mesh[PROP_METADATA] = json.dumps(model.metadata, sort_keys=True, default=str)
    mesh[PROP_VERSION] = data_version(mesh) + 1
    mesh[PROP_RENDER_VERTICES] = 0  # the render rows are gone: stale until regenerated
    for name in RENDER_PROPS:
        if name in mesh:
            del mesh[name]
    mesh.update()
    sync_display(mesh)


def write_render_geometry(mesh, vertices: np.ndarray, faces: np.ndarray, key: str,
                          error: float = 0.0, seconds: float = 0.0, colors: np.ndarray | None = None) -> None:
    """Replace the render rows and faces of a SLIM mesh with a triangle mesh
    in the mesh's own (model) space; the SLIM arrays stay bit for bit and
    `slim_version` is not bumped (the key records it).  Empty `faces` clears
    the render geometry.  `colors` (V, 3) linear RGB of the render vertices
    (render_mesh's) go to the `slim_color` attribute when the model has node
    colours; without them those rows are black."""
    where = f"SLIM data of mesh '{mesh.name}'"
    columns, ints = _read_columns(mesh, where, raw=True)
    n = int(mesh[PROP_NODES])
    base = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", base)
    base = base.reshape(-1, 3)[:n + N_CORNERS]
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3) if len(faces) else np.zeros((0, 3))
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise SlimFormatError(f"{where}: render faces index past the {len(vertices)} render vertices")
    rows = n + N_CORNERS + len(vertices)

    has_colors = all(name in columns for name in COLOR_ATTRS)
    _remove_own_attributes(mesh)
    mesh.clear_geometry()
    mesh.vertices.add(rows)
    mesh.vertices.foreach_set("co", np.concatenate([base, vertices.astype(np.float32)]).ravel())
    if len(faces):
        n_faces = len(faces)
        mesh.loops.add(3 * n_faces)
        mesh.loops.foreach_set("vertex_index", (faces + (n + N_CORNERS)).astype(np.int32).ravel())
        mesh.polygons.add(n_faces)
        mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * n_faces, 3, dtype=np.int32))
        mesh.polygons.foreach_set("loop_total", np.full(n_faces, 3, dtype=np.int32))
        mesh.polygons.foreach_set("use_smooth", np.ones(n_faces, dtype=bool))
    for name in FLOAT64_ATTRS + (COLOR_ATTRS if has_colors else ()):
        padded = np.zeros(2 * rows, dtype=np.int32)
        padded[:2 * (n + N_CORNERS)] = columns[name]
        mesh.attributes.new(name, 'INT32_2D', 'POINT').data.foreach_set("value", padded)
    for name in INT_ATTRS:
        padded = np.zeros(rows, dtype=np.int32)
        padded[:n + N_CORNERS] = ints[name]
        mesh.attributes.new(name, 'INT', 'POINT').data.foreach_set("value", padded)
    if has_colors:
        node_colors = np.stack([columns[a][:2 * n].view(np.float64) for a in COLOR_ATTRS], axis=1)
        render = np.zeros((len(vertices), 3))
        if colors is not None and len(faces):
            render = np.asarray(colors, dtype=np.float64).reshape(-1, 3)
            if render.shape != vertices.shape:
                raise SlimFormatError(f"{where}: {len(render)} render colours for {len(vertices)} render vertices")
        full = np.zeros((rows, 3))
        full[:n], full[n + N_CORNERS:] = node_colors, render
        _write_display_colors(mesh, full, rows)
    mesh[PROP_LAYOUT] = LAYOUT_VERSION
    mesh[PROP_RENDER_VERTICES] = len(vertices)
    if len(faces):
        mesh[PROP_RENDER_KEY] = str(key)
        mesh[PROP_RENDER_ERROR] = float(error)
        mesh[PROP_RENDER_SECONDS] = float(seconds)
    else:
        for name in RENDER_PROPS:
            if name in mesh:
                del mesh[name]
    mesh.update(calc_edges=True)
    sync_display(mesh)


def _remove_own_attributes(mesh) -> None:
    for name in OWN_ATTRS:
        attr = mesh.attributes.get(name)
        if attr is not None:
            mesh.attributes.remove(attr)


def _write_display_colors(mesh, colors: np.ndarray, rows: int) -> None:
    """The FLOAT_COLOR `slim_color` (linear RGBA, alpha 1) on every row,
    made the active and render colour attribute."""
    rgba = np.ones((rows, 4), dtype=np.float32)
    rgba[:, :3] = 0.0
    rgba[:len(colors), :3] = colors
    attr = mesh.attributes.new(RENDER_COLOR_ATTR, 'FLOAT_COLOR', 'POINT')
    attr.data.foreach_set("color", rgba.ravel())
    group = mesh.color_attributes
    group.active_color_name = RENDER_COLOR_ATTR
    group.default_color_name = RENDER_COLOR_ATTR  # the render colour: Cycles, EEVEE, Workbench
    for i, a in enumerate(group):
        if a.name == RENDER_COLOR_ATTR:
            group.render_color_index = i


def clear_render_geometry(mesh) -> None:
    if render_vertex_count(mesh) or len(mesh.polygons):
        write_render_geometry(mesh, np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), "")


def _float64_columns(model: SlimModel) -> dict[str, np.ndarray]:
    cols = {
        "slim_cx": model.centers[:, 0], "slim_cy": model.centers[:, 1], "slim_cz": model.centers[:, 2],
        "slim_radius": model.radii, "slim_error": model.errors,
    }
    coeff_rows = np.ascontiguousarray(model.coeffs.T, dtype=np.float64)  # one copy, not 20 strided ones
    for i, name in enumerate(COEFF_ATTRS):
        cols[name] = coeff_rows[i]
    if model.colors is not None:
        for i, name in enumerate(COLOR_ATTRS):
            cols[name] = model.colors[:, i]
    return {k: np.ascontiguousarray(v, dtype=np.float64) for k, v in cols.items()}


def mesh_from_model(model: SlimModel, name: str):
    mesh = bpy.data.meshes.new(name)
    try:
        write_model_to_mesh(mesh, model)
    except Exception:
        bpy.data.meshes.remove(mesh)
        raise
    return mesh


def object_from_model(context, model: SlimModel, name: str):
    """A new SLIM object in the active collection, selected and active.
    Validates first, so a bad model creates nothing."""
    mesh = mesh_from_model(model, name)
    obj = bpy.data.objects.new(name, mesh)
    configure_display(obj)
    return link_as_active(context, obj)


def link_as_active(context, obj):
    """Link `obj` into the active collection as the only selected, active
    object (what Blender's own add and import operators leave)."""
    context.view_layer.active_layer_collection.collection.objects.link(obj)
    for other in context.selected_objects:
        other.select_set(False)
    obj.select_set(True)
    context.view_layer.objects.active = obj
    return obj


def managed_display(mesh) -> str:
    """What the add-on shows a carrier as: 'TEXTURED' (Blender's default)
    once it holds render rows, which Blender draws, picks and outlines like
    any mesh (the exact preview is composited over them, viewport.py), and
    'BOUNDS' while it holds only loose vertices, which Blender would draw
    as a dot per node (it draws the points of vertex-only meshes)."""
    return 'TEXTURED' if render_vertex_count(mesh) else 'BOUNDS'


def configure_display(obj) -> None:
    """Let the add-on manage `obj`'s display (managed_display), without the
    bounds box overlay; PROP_DISPLAY records what it set, so a display the
    user picks later (Object > Viewport Display) is left alone."""
    obj.display_type = managed_display(obj.data)
    obj.show_bounds = False
    obj[PROP_DISPLAY] = obj.display_type


def sync_display(mesh) -> None:
    """After the render rows of `mesh` appeared or went: its users whose
    display the add-on still manages follow managed_display."""
    want = managed_display(mesh)
    for obj in bpy.data.objects:
        if obj.data is mesh and obj.get(PROP_DISPLAY) == obj.display_type != want:
            obj.display_type = want
            obj[PROP_DISPLAY] = want


def migrate_display(objects) -> int:
    """Files saved before PROP_DISPLAY showed every SLIM object as 'BOUNDS':
    those come under the add-on's management once (an object without the
    mark and with another display was set by its user). Returns how many
    changed."""
    changed = 0
    for obj in objects:
        if (obj.library is None and PROP_DISPLAY not in obj and is_slim_object(obj)
                and obj.display_type == 'BOUNDS'):
            configure_display(obj)
            changed += 1
    return changed


# ------------------------------------------------------------------ reading
def model_from_object(obj) -> SlimModel:
    if not is_slim_object(obj):
        raise SlimFormatError(f"object '{getattr(obj, 'name', obj)}' is not a SLIM surface")
    return model_from_mesh(obj.data)


def model_from_mesh(mesh) -> SlimModel:
    """Read and validate the arrays; SlimFormatError names what is wrong."""
    where = f"SLIM data of mesh '{mesh.name}'"
    columns, ints = _read_columns(mesh, where)
    try:
        metadata = json.loads(mesh.get(PROP_METADATA, "{}"))
    except (TypeError, ValueError) as exc:
        raise SlimFormatError(f"{where}: '{PROP_METADATA}' is not valid JSON ({exc})") from None
    if not isinstance(metadata, dict):
        raise SlimFormatError(f"{where}: '{PROP_METADATA}' must be a JSON object")
    model = SlimModel(
        centers=np.stack([columns[a] for a in CENTER_ATTRS], axis=1),
        radii=columns["slim_radius"].copy(),
        degrees=_checked_degrees(ints["slim_degree"], where),
        coeffs=np.stack([columns[a] for a in COEFF_ATTRS], axis=1),
        parents=ints["slim_parent"].astype(np.int64),
        errors=columns["slim_error"].copy(),
        oriented=bool(mesh.get(PROP_ORIENTED, True)),
        metadata=metadata,
        colors=np.stack([columns[a] for a in COLOR_ATTRS], axis=1) if COLOR_ATTRS[0] in columns else None,
    )
    try:
        model.validate()
    except SlimValidationError as exc:
        raise SlimFormatError(f"{where}: {exc}") from None
    return model


def _read_columns(mesh, where: str, raw: bool = False, only: tuple | None = None) -> tuple[dict, dict]:
    """The node columns: float64 (by attribute name) and int32 ones, N rows;
    with `raw`, the int32 bits of the N + 2 node and corner rows; `only`:
    just these float64 columns (and the int ones)."""
    layout = mesh.get(PROP_LAYOUT)
    if layout not in READABLE_LAYOUTS:
        raise SlimFormatError(f"{where}: unknown layout version {layout!r} "
                              f"(this add-on reads {', '.join(map(str, READABLE_LAYOUTS))})")
    try:
        n = int(mesh[PROP_NODES])
    except (KeyError, TypeError, ValueError):
        raise SlimFormatError(f"{where}: missing or bad '{PROP_NODES}' property") from None
    rows = len(mesh.vertices)
    render_rows = render_vertex_count(mesh) if layout >= 2 else 0
    if n < 0 or rows != n + N_CORNERS + render_rows:
        extra = f" and {render_rows} render vertices" if render_rows else ""
        raise SlimFormatError(
            f"{where}: {rows} vertices for {n} nodes{extra} (expected {n + N_CORNERS + render_rows}); "
            "the carrier mesh was edited")
    keep = n + N_CORNERS if raw else n
    columns = {}
    present = [name for name in COLOR_ATTRS if mesh.attributes.get(name) is not None]
    if present and len(present) != len(COLOR_ATTRS):
        missing = [name for name in COLOR_ATTRS if name not in present]
        raise SlimFormatError(f"{where}: node colour attribute(s) {', '.join(missing)} missing "
                              f"(the colours are {', '.join(COLOR_ATTRS)})")
    for name in (FLOAT64_ATTRS + tuple(present)) if only is None else only:
        bits = _read_attribute(mesh, name, "INT32_2D", "value", 2 * rows, where)
        columns[name] = bits[:2 * keep] if raw else bits.view(np.float64)[:n]
    ints = {name: _read_attribute(mesh, name, 'INT', "value", rows, where)[:keep] for name in INT_ATTRS}
    return columns, ints


def mesh_matches_model(mesh, model: SlimModel) -> bool:
    """True when the mesh's arrays hold exactly `model` (bit for bit): lets
    a cache survive depsgraph updates that re-tag an unchanged mesh."""
    try:
        columns, ints = _read_columns(mesh, "")
    except SlimFormatError:
        return False
    if len(columns["slim_radius"]) != model.node_count:
        return False
    expected = _float64_columns(model)
    if set(columns) != set(expected):  # colours on one side only
        return False
    return (all(columns[k].view(np.uint64).tobytes() == expected[k].view(np.uint64).tobytes() for k in expected)
            and np.array_equal(ints["slim_degree"], model.degrees)
            and np.array_equal(ints["slim_parent"], model.parents)
            and bool(mesh.get(PROP_ORIENTED, True)) == model.oriented)


def carrier_positions(model: SlimModel) -> np.ndarray:
    """(N + 2, 3) float64: the vertex positions write_model_to_mesh sets."""
    lo, hi = model.bounds(leaves_only=True)
    return np.concatenate([model.centers, lo[None], hi[None]])


def sync_carrier(mesh) -> str:
    """Keep the node arrays in step with the carrier's vertices.

    Apply Transform (or moving all points in Edit Mode) moves the vertices
    but not the exact arrays. When the vertices are an affine image of the
    stored positions, that map is applied to the model (similarities
    exactly; other maps per node, inside enlarged supports) and written
    back. Returns what was done ("" when the vertices are in step); raises
    SlimFormatError when the vertices were edited in some other way."""
    where = f"SLIM data of mesh '{mesh.name}'"
    # Cheap: the columns the positions come from, no validation unless needed
    # (a million-node import spent 0.3 s here reading all 25).
    columns, ints = _read_columns(mesh, where, only=CENTER_ATTRS + ("slim_radius",))
    centers = np.stack([columns[a] for a in CENTER_ATTRS], axis=1)
    parents = ints["slim_parent"]
    if np.any((parents < -1) | (parents >= len(centers))):
        return ""  # corrupt: the draw reports it
    expected = carrier_positions(SlimModel(centers, columns["slim_radius"], np.ones(len(centers)),
                                           np.zeros((len(centers), N_MONOMIALS)), parents))
    positions = np.empty(3 * len(mesh.vertices), dtype=np.float32)
    mesh.vertices.foreach_get("co", positions)
    positions = positions.reshape(-1, 3)[:len(expected)].astype(np.float64)  # render rows follow
    if np.array_equal(positions, expected.astype(np.float32)):
        return ""
    model = model_from_mesh(mesh)
    source = np.hstack([expected, np.ones((len(expected), 1))])
    solution, *_ = np.linalg.lstsq(source, positions, rcond=None)
    residual = np.abs(source @ solution - positions).max()
    size = max(float(np.ptp(positions, axis=0).max()), float(np.abs(positions).max()), 1e-30)
    if not residual <= 1e-5 * size:
        raise SlimFormatError(
            f"SLIM data of mesh '{mesh.name}': its vertices were edited (not moved as a whole); "
            "the surface ignores the edit: undo it")
    matrix = np.eye(4)
    matrix[:3, :3], matrix[:3, 3] = solution[:3].T, solution[3]
    write_model_to_mesh(mesh, model_in_world(model, matrix, enclose=True, name=mesh.name))
    return f"applied the carrier's transform to the SLIM data of mesh '{mesh.name}'"


def _read_attribute(mesh, name, data_type, key, count, where) -> np.ndarray:
    attr = mesh.attributes.get(name)
    if attr is None:
        raise SlimFormatError(f"{where}: attribute '{name}' is missing")
    if attr.data_type != data_type or attr.domain != 'POINT':
        raise SlimFormatError(
            f"{where}: attribute '{name}' is {attr.data_type} on {attr.domain}, expected {data_type} on POINT")
    out = np.empty(count, dtype=np.int32)
    attr.data.foreach_get(key, out)
    return out


def _checked_degrees(values: np.ndarray, where: str) -> np.ndarray:
    bad = np.flatnonzero((values < 1) | (values > 3))
    if bad.size:
        raise SlimFormatError(f"{where}: node {bad[0]}: field 'degrees' must be 1, 2 or 3, got {int(values[bad[0]])}")
    return values.astype(np.int8)
