"""`stability [--stages cpu,gpu,fit,polygonize] [--markdown] [--write PAGE]`:
run the numerical stability cases of slim_verify/stability and print the
table (case, stage, worst depth / normal / distance error, NaN count, the
result against the case's bound: pass, FAIL, open (a known miss, listed in
docs/STABILITY.md's open findings) or skipped) and the summary line.
`--write PAGE` also rewrites PAGE's generated block with the Markdown table
(`make stability` does this for docs/STABILITY.md).  Exit 0 when no case
failed, 1 otherwise.  The gpu stage needs Blender's gpu module
(`import bpy`); without it its cases are listed as skipped.
"""

from __future__ import annotations

import sys

from slim_verify import stability
from ..core.errors import SlimInputError


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("stability", help="run the numerical stability cases and print their table",
                              description="Stiff and extreme cases for the reference ray caster, the GPU "
                                          "passes, the fitter and the polygonizer, each measured against "
                                          "its bound (docs/STABILITY.md).")
    p.add_argument("--stages", default=",".join(stability.STAGES), type=_stages,
                   help=f"comma-separated stages (default {','.join(stability.STAGES)})")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    p.add_argument("--write", metavar="PAGE", default="",
                   help="also rewrite the generated block of PAGE (docs/STABILITY.md) with the Markdown table")
    p.add_argument("--cases", metavar="TEXT", default="",
                   help="only the cases whose name contains TEXT")
    p.add_argument("-v", "--verbose", action="store_true", help="print each case on stderr as it finishes")
    p.set_defaults(run=run)


def _stages(text: str) -> tuple[str, ...]:
    import argparse

    stages = tuple(s.strip() for s in text.split(",") if s.strip())
    bad = [s for s in stages if s not in stability.STAGES]
    if bad or not stages:
        raise argparse.ArgumentTypeError(f"stages must be among {','.join(stability.STAGES)}, got {text!r}")
    return stages


def gpu_env() -> stability.Env:
    """An Env whose gpu_render draws with one SlimGpuRenderer (shader
    variants compiled once); gpu_render stays None without Blender."""
    try:
        import bpy  # noqa: F401  (the gpu module needs bpy first)
        import gpu
    except ImportError:
        return stability.Env()
    from ..blender.gpu_context import ensure_gpu_context
    from ..blender.gpu_renderer import SlimGpuRenderer

    ensure_gpu_context()
    renderer = SlimGpuRenderer()

    def render(model, camera, options):
        # One owner: each new model replaces the previous texture.
        gm = renderer.model("stability", id(model), model)
        renderer.render(gm, camera.view_matrix(), camera.projection_matrix(), camera.width, camera.height, options)
        return renderer.read_buffers()

    device = f"{gpu.platform.backend_type_get()} {gpu.platform.renderer_get()}"
    return stability.Env(gpu_render=render, gpu_device=device)


def run(args) -> int:
    if args.write and (args.cases or tuple(args.stages) != stability.STAGES):
        raise SlimInputError("--write rewrites the page's whole table: run it with every stage and case")
    env = gpu_env() if "gpu" in args.stages else stability.Env()
    selected = [c for c in stability.cases(args.stages) if args.cases in c.name]
    if not selected:
        raise SlimInputError(f"no stability case matches {args.cases!r} in stages {','.join(args.stages)}")
    results = []
    for case in selected:
        result = stability.run_case(case, env)
        results.append(result)
        if args.verbose:
            print(f"{result.seconds:7.2f} s  {case.stage:10s} {case.name}: {result.status}", file=sys.stderr,
                  flush=True)
    print(stability.format_table(results, markdown=args.markdown))
    if env.gpu_device:
        print(f"\nGPU: {env.gpu_device}")
    print(f"\n{stability.summary_line(results)}")
    if args.write:
        stability.write_page_block(args.write, results, env.gpu_device)
        print(f"wrote the generated block of {args.write}")
    return 1 if any(r.status == "FAIL" for r in results) else 0
