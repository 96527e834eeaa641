"""Render geometry: what Cycles, EEVEE and Workbench render of a SLIM object.

A SLIM object's carrier mesh holds, after its node and corner rows, a
triangle mesh from the render polygonizer (core.mesh.render_mesh) in the
mesh's own space: ordinary Blender mesh data, so F12, `blender -b -f/-a`,
farm workers without this add-on, material slots, modifiers, parenting,
animation and linked duplicates all render it natively (datablock.py has the
layout).  The object still displays as 'BOUNDS', which Solid and Material
Preview shading skip, so the GPU preview stays what the viewport shows.

Never stale: the mesh records the key the rows came from (`key_for`: the
SLIM data version and the resolution setting); every write of the SLIM data
drops the rows.  Geometry is regenerated where it is missing or stale:

- before a render (`render_pre`): in `blender -b` the handler runs on the
  main thread and generates it synchronously;  in the UI the render job calls
  it from a worker thread, where Blender data must not be edited, so it only
  warns; there the keeper (below) has already made it current;
- before a save (`save_pre`), so a file sent to a farm holds current geometry;
- in the UI, by the keeper: after a change, a debounced `bpy.app.timers`
  job polygonizes stale, render-visible objects in a worker thread and writes
  the result on the main thread (never while a render job runs);
- by Object > SLIM > Update Render Geometry (operators_render.py).

A model with node colours gets its render mesh's blended vertex colours in
the carrier's `slim_color` attribute (datablock.py), the active colour
attribute: Workbench's Attribute colour mode and a material's Color
Attribute node show them.

An object that cannot be meshed (polygonizer error, memory) is skipped: its
render geometry is removed (it renders without it rather than stale) and the
object is reported by name with the reason.  Esc in the operator cancels
before anything is written.
"""

from __future__ import annotations

import contextlib
import sys
import threading
import time
from dataclasses import dataclass, field

import bpy

from ..core.errors import SlimCancelled, SlimError
from ..core.mesh.render_cache import RenderMeshCache
from . import datablock

KEY_FORMAT = "r1"  # bump when the render mesh of the same data and setting changes
KEEPER_DELAY = 1.0  # seconds of quiet after a change before the UI keeper polygonizes
KEEPER_POLL = 0.25


# ------------------------------------------------------ the one mesher call
# Render meshes by content (core/mesh/render_cache.py): a resolution tried
# before or a re-import in the same session reuses the mesh made for the
# same arrays and resolution instead of polygonizing again.
MESHES = RenderMeshCache()


def build_mesh(model, resolution: float, progress=None):
    """The render mesh of a model at a resolution (fraction of the diagonal):
    made once per session for each content (stats["reused"] when it was)."""
    from .. import api

    mesh, _ = MESHES.build(model, resolution, lambda m, r, p: api.render_mesh(m, r, progress=p), progress)
    return mesh


def default_resolution(model) -> float:
    from ..core.mesh.render_mesh import default_render_resolution

    return float(default_render_resolution(model))


# ---------------------------------------------------------------- planning
def setting_of(objects) -> float:
    """The resolution setting of a mesh's users: the finest explicit one
    (linked duplicates share one render mesh), 0.0 (automatic) when none is set."""
    values = [o.slim.render_resolution for o in objects if o.slim.render_resolution > 0.0]
    return min(values) if values else 0.0


def users_of(mesh) -> list:
    return [o for o in bpy.data.objects if o.data is mesh]


def key_for(mesh, setting: float) -> str:
    res = "auto" if setting <= 0.0 else f"{setting:.6g}"  # the property is float32
    return f"{KEY_FORMAT} v{datablock.data_version(mesh)} res {res}"


def is_current(mesh, setting: float) -> bool:
    return datablock.render_key(mesh) == key_for(mesh, setting)


def group_by_mesh(objects) -> list[tuple]:
    """[(mesh, setting, [objects])] for the local SLIM meshes among `objects`'
    data (a library's mesh renders with the geometry its file holds)."""
    groups: dict[int, tuple] = {}
    for obj in objects:
        if not datablock.is_slim_object(obj) or obj.data.library is not None:
            continue
        groups.setdefault(obj.data.session_uid, (obj.data, []))[1].append(obj)
    users = {uid: users_of(mesh) for uid, (mesh, _) in groups.items()}
    return [(mesh, setting_of(users[uid]), listed) for uid, (mesh, listed) in groups.items()]


@dataclass
class Task:
    """One mesh to (re)generate; read on the main thread, computed anywhere."""

    mesh_name: str
    object_names: list
    version: int
    setting: float
    key: str
    model: object = None
    resolution: float = 0.0
    result: object = None
    error: str = ""

    @property
    def label(self) -> str:
        return ", ".join(f"'{n}'" for n in self.object_names)


def plan(objects, force: bool = False) -> list[Task]:
    """Tasks for the stale (or, with `force`, all) meshes of `objects`. A mesh
    whose SLIM data cannot be read gets a task with `error` set."""
    tasks = []
    for mesh, setting, users in group_by_mesh(objects):
        if not force and is_current(mesh, setting):
            continue
        task = Task(mesh.name, sorted(o.name for o in users), datablock.data_version(mesh),
                    setting, key_for(mesh, setting))
        try:
            task.model = datablock.model_from_mesh(mesh)
            task.resolution = setting if setting > 0.0 else default_resolution(task.model)
        except SlimError as exc:
            task.error = str(exc)
        tasks.append(task)
    return tasks


def compute(tasks: list[Task], progress=None) -> None:
    """Polygonize every task (pure numpy: safe in a worker thread). Errors
    are kept per task; SlimCancelled (from `progress`) propagates."""
    for i, task in enumerate(tasks):
        if task.error:
            continue
        step = None
        if progress is not None:
            def step(fraction, message="", _i=i, _task=task):
                progress((_i + fraction) / len(tasks), f"{_task.mesh_name}: {message}")
        try:
            task.result = build_mesh(task.model, task.resolution, progress=step)
        except SlimCancelled:
            raise
        except MemoryError:
            task.error = "out of memory while polygonizing (raise its Render Resolution)"
        except SlimError as exc:
            task.error = str(exc)
        if task.result is not None and len(task.result.faces) == 0:
            task.result, task.error = None, "the polygonizer found no surface at this resolution"


@dataclass
class Report:
    updated: list = field(default_factory=list)  # log lines
    failed: list = field(default_factory=list)  # "'obj': why"
    seconds: float = 0.0


def write(tasks: list[Task], report: Report | None = None) -> Report:
    """Write computed tasks on the main thread. A mesh whose data changed
    since it was read is left stale (the next update regenerates it)."""
    report = report or Report()
    for task in tasks:
        mesh = bpy.data.meshes.get(task.mesh_name)
        if mesh is None or not datablock.is_slim_mesh(mesh) or datablock.data_version(mesh) != task.version:
            continue
        if task.error:
            datablock.clear_render_geometry(mesh)
            report.failed.append(f"{task.label}: {task.error}")
            continue
        r = task.result
        datablock.write_render_geometry(mesh, r.vertices, r.faces, task.key, r.expected_error, r.seconds,
                                        r.colors)
        report.updated.append(
            f"{task.label}: {len(r.vertices):,} vertices, {len(r.faces):,} triangles in {r.seconds:.2f} s "
            f"(resolution {task.resolution:.4g} of the diagonal, error {r.expected_error:.3g})"
            + (", the same model's mesh reused" if r.stats.get("reused") else ""))
        report.seconds += r.seconds
    return report


def update(objects, *, force: bool = False, progress=None, log=None) -> Report:
    """Synchronously bring the render geometry of `objects` up to date (main
    thread). `log(line)` receives one line per object (default: stderr)."""
    tasks = plan(objects, force)
    compute(tasks, progress)
    report = write(tasks)
    emit = log or _print
    for line in report.updated:
        emit(f"SLIM render geometry of {line}")
    for line in report.failed:
        emit(f"SLIM: {line}; rendering without it")
    return report


def _print(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


# ----------------------------------------------------------------- scope
def render_objects(scene) -> list:
    """SLIM objects a render of `scene` may include (every view layer that
    renders; visibility keyframes may change per frame, so hidden ones count)."""
    found, seen = [], set()
    for layer in scene.view_layers:
        if not layer.use:
            continue
        for obj in layer.objects:
            if obj.session_uid not in seen and datablock.is_slim_object(obj):
                seen.add(obj.session_uid)
                found.append(obj)
    return found


def saved_objects() -> list:
    """SLIM objects of every scene of the file (what a farm may render)."""
    return [o for o in bpy.data.objects if datablock.is_slim_object(o) and o.users_scene]


def stale_objects(objects) -> list:
    return [o for mesh, setting, users in group_by_mesh(objects) if not is_current(mesh, setting) for o in users]


# --------------------------------------------------------------- handlers
_suspended = 0  # > 0 while the add-on renders the scene for itself (render_composite.py)


@contextlib.contextmanager
def suspended():
    """No generation before renders inside this block: Render Preview's
    scene pass hides the SLIM objects and needs no render meshes."""
    global _suspended
    _suspended += 1
    try:
        yield
    finally:
        _suspended -= 1


def on_render_pre(scene, *_args) -> None:
    if _suspended:
        return
    objects = render_objects(scene)
    if threading.current_thread() is threading.main_thread():
        start = time.perf_counter()
        report = update(objects)
        if report.updated or report.failed:
            _print(f"SLIM: render geometry ready in {time.perf_counter() - start:.2f} s")
        return
    stale = stale_objects(objects)
    if stale:  # the UI's render job thread: Blender data is not ours to edit here
        _print("SLIM: render geometry out of date for " + ", ".join(f"'{o.name}'" for o in stale)
               + "; run Object > SLIM > Update Render Geometry (the render uses what the file holds)")


def on_save_pre(*_args) -> None:
    if KEEPER.job is not None:
        KEEPER.finish(wait=True)
    update(saved_objects())


class Keeper:
    """The UI's debounced generator: polygonizes in a worker thread, writes
    on the main thread from a timer; never runs in background mode."""

    def __init__(self) -> None:
        self.job = None  # (thread, tasks, box)
        self.scheduled = False

    def schedule(self) -> None:
        if bpy.app.background or self.scheduled:
            return
        self.scheduled = True
        bpy.app.timers.register(self.tick, first_interval=KEEPER_DELAY)

    def tick(self):
        if self.job is not None:
            if self.job[0].is_alive():
                return KEEPER_POLL
            self.finish()
        if bpy.app.is_job_running('RENDER'):
            return KEEPER_DELAY
        scene = getattr(bpy.context, "scene", None)
        tasks = plan(render_objects(scene)) if scene is not None else []
        if not tasks:
            self.scheduled = False
            return None
        box = {}

        def run():
            try:
                compute(tasks)
            except Exception as exc:  # reported by finish() on the main thread
                box["error"] = exc

        thread = threading.Thread(target=run, name="slim-render-geometry", daemon=True)
        self.job = (thread, tasks, box)
        thread.start()
        return KEEPER_POLL

    def finish(self, wait: bool = False) -> None:
        thread, tasks, box = self.job
        if wait:
            thread.join()
        self.job = None
        if "error" in box:
            _print(f"SLIM: render geometry not generated: {box['error']}")
            return
        report = write(tasks)
        for line in report.updated:
            _print(f"SLIM render geometry of {line}")
        for line in report.failed:
            _print(f"SLIM: {line}; rendering without it")

    def on_depsgraph_update(self, depsgraph) -> None:
        if bpy.app.background or self.scheduled:
            return
        if any(isinstance(u.id, (bpy.types.Mesh, bpy.types.Object)) for u in depsgraph.updates):
            scene = getattr(bpy.context, "scene", None)
            if scene is not None and stale_objects(render_objects(scene)):
                self.schedule()

    def stop(self) -> None:
        if bpy.app.timers.is_registered(self.tick):
            bpy.app.timers.unregister(self.tick)
        if self.job is not None:
            self.job[0].join()
            self.job = None
        self.scheduled = False


KEEPER = Keeper()
