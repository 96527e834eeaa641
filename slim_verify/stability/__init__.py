"""Numerical stability on stiff and extreme cases: the cases, their
measured bounds and the code that measures them (issue 8).

    cases(stages=None) -> list[StabilityCase]     every case, or those of some stages
    run_case(case, env) -> CaseResult             measure one case, judge it by its bound
    run_cases(stages, env) -> list[CaseResult]
    format_table(results, markdown=False) -> str  the table of docs/STABILITY.md
    summary_line(results) -> str                  its "N of M cases passed ..." line
    markdown_block(results, device) -> str        the generated block of docs/STABILITY.md
    write_page_block(page, results, device)       rewrite that block in the page, atomically

Modules by stage: base (bounds, checks, results), truth (extended
precision roots), metrics (buffers against buffers, judge), models and
scenes (shared by cpu and gpu), cpu, gpu, fit, polygonize, runner
(cases, run_case), report (the table and the page's generated block).

Stages:

- "cpu": the float64 reference ray caster (core/render/raycast.py) against analytic
  truth (ray-quadric and ray-plane roots in extended precision), or
  against itself where the model is not analytic (translation invariance).
- "gpu": the GPU passes against the reference on the same scenes; needs a
  `gpu_render(model, camera, options) -> buffers` in `Env` (the core never
  imports bpy; cli/cmd_stability.py and the tests provide one).
- "fit": core/fit on hostile scans, the rendered result against the true
  surface.
- "polygonize": core/mesh/polygonize.py on thin sheets, near-touching parts and
  singular points on lattice corners, vertices against the true surface.

Render cases measure, over the covered pixels (the union of both masks, so
a pixel only one side covers counts as a failure): the depth error as a
fraction of a length scale (the model's bounding diagonal unless the case
says otherwise) and the normal error in degrees, and count NaN/Inf where
the buffer contract (docs/RENDERING.md) allows none.  A bound asks for the
depth error to stay within `depth` on at least `depth_fraction` of the
covered pixels (the same for normals) and may add named checks on other
measured quantities.  The GPU bounds are the renderer's targets: depth
<= 1e-4 of the diagonal on >= 99.5 % of the covered pixels, normals
<= 1 degree on >= 99 %.  Reference bounds were measured (docs/STABILITY.md
has the numbers) and are set with a margin over them.
"""

from slim_addon.core.render.options import RenderOptions

from .base import (GPU_BOUND, GPU_DEPTH, GPU_DEPTH_FRACTION, GPU_NORMAL_DEG, GPU_NORMAL_FRACTION, IMAGE, LONG,
                   STAGES, Bound, CaseResult, Check, Env, Measurement, StabilityCase)
from .cpu import cpu_render_case
from .fit import FIT_BOUND, FIT_TOLERANCE, measure_fit
from .gpu import gpu_render_case
from .metrics import angle_deg, buffer_garbage, compare_buffers, judge
from .models import (_concatenate, ellipsoid_at, framing, grid_plane_model, quadric_nodes, sheets_model,
                     sphere_at, unit_sphere)
from .polygonize import _anchor_node, measure_mesh
from .report import (BLOCK_NAME, COLUMNS, STATUSES, format_table, markdown_block, parse_block, render_block,
                     result_row, result_status, row_status, summary_line, write_page_block)
from .runner import cases, run_case, run_cases
from .scenes import CPU_EXACT, CPU_FAR, Scene, _sphere_scene
from .truth import QuadricSurface, SheetsSurface, truth_buffers

__all__ = [
    "GPU_BOUND", "GPU_DEPTH", "GPU_DEPTH_FRACTION", "GPU_NORMAL_DEG", "GPU_NORMAL_FRACTION", "IMAGE", "LONG",
    "STAGES", "Bound", "CaseResult", "Check", "Env", "Measurement", "StabilityCase", "cpu_render_case",
    "FIT_BOUND", "FIT_TOLERANCE", "measure_fit", "gpu_render_case", "angle_deg", "buffer_garbage",
    "compare_buffers", "judge", "ellipsoid_at", "framing", "grid_plane_model", "quadric_nodes", "sheets_model",
    "sphere_at", "unit_sphere", "measure_mesh", "BLOCK_NAME", "COLUMNS", "STATUSES", "format_table", "markdown_block",
    "parse_block", "render_block", "result_row", "result_status", "row_status", "summary_line",
    "write_page_block", "cases",
    "run_case", "run_cases", "CPU_EXACT", "CPU_FAR", "Scene", "QuadricSurface", "SheetsSurface",
    "truth_buffers", "RenderOptions",
    # shared with the tests (case builders)
    "_anchor_node", "_concatenate", "_sphere_scene",
]
