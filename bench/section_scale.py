"""Scans that outgrow one process (issue 17): points against fit time and
peak memory, --workers 1 against 2, and a local two-worker Dask cluster
against --workers 2; on the bench page and in docs/SCALING.md's generated
block "scale (bench/section_scale.py)".

    .venv/bin/python -m bench.section_scale [--sizes 100000 1000000] [--quick] [--no-doc] [--out ROWS.json]
    .venv/bin/python -m bench.section_scale --table-from ROWS.json [MORE.json ...]

The rows are saved after every case (--out, default out/bench/scale.json),
so a run made in a checkout at a fixed commit (the fit runs the checkout's
code) can write this checkout's block with --table-from.

Also a section of bench/report.py (NEEDS_GPU = False, run(page, plan,
fitted, gpu_device)).  Each case samples N points from the armadillo scan
mesh's triangles (area-weighted, seeded), moves each along its normal by
Gaussian noise of NOISE tolerances, writes them as a binary PLY with normals
and fits that file with the CLI (`fit --workers W` or `--cluster`) in a
child process.  Columns:

  seconds   wall seconds of the CLI's fit (reading included); the machine
            may be shared, so ratios within one run are the steadier figure
  peak MB   the largest sum of resident memory over the child and all its
            descendants (workers, cluster processes), sampled every 0.1 s
  p99, max  the distance from MEASURE_POINTS of the points to the rendered
            surface (core/fit/metrics.surface_distances), in tolerances
  tiles     how many tiles the fit used (1: an ordinary fit)
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent

NEEDS_GPU = False
SCAN = REPO.parent / "shared" / "scans" / "armadillo.obj"
DOC = REPO / "docs" / "SCALING.md"
BLOCK = "scale (bench/section_scale.py)"
SIZES = (100_000, 300_000, 1_000_000, 3_000_000, 10_000_000)
QUICK_SIZES = (60_000,)
QUICK_TILE_POINTS = 20_000  # --quick: small tiles so the tiled path and its runners run in seconds
COMPARE_SIZE = 1_000_000  # the size fitted with 1 and 2 workers and on the cluster
NOISE = 0.25  # Gaussian noise along the normal, in tolerances (1e-3 of the diagonal)
MEASURE_POINTS = 200_000  # points whose distance to the surface is measured (a seeded subsample)


def sample_scan(n: int, path: Path, seed: int = 0) -> None:
    """N noisy points with normals from the scan mesh, as a binary PLY."""
    import numpy as np
    import trimesh

    mesh = trimesh.load(SCAN, process=False, force="mesh")
    rng = np.random.default_rng(seed)
    tri = mesh.vertices[mesh.faces]
    area = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    face = rng.choice(len(area), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = tri[face]
    p = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    nrm = mesh.face_normals[face]
    diag = float(np.linalg.norm(mesh.vertices.max(axis=0) - mesh.vertices.min(axis=0)))
    p = p + nrm * rng.normal(scale=NOISE * 1e-3 * diag, size=(n, 1))
    rec = np.zeros(n, dtype=[(k, "<f8") for k in ("x", "y", "z")] + [(k, "<f4") for k in ("nx", "ny", "nz")])
    for k, axis in enumerate("xyz"):
        rec[axis], rec["n" + axis] = p[:, k], nrm[:, k]
    head = (f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n"
            + "".join(f"property double {a}\n" for a in "xyz") + "".join(f"property float n{a}\n" for a in "xyz")
            + "end_header\n")
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        rec.tofile(fh)


def _tree_rss(root: int) -> int:
    """Resident bytes of `root` and every descendant (from /proc)."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                stat = fh.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        pid = int(entry)
        children.setdefault(int(stat[1]), []).append(pid)
        rss[pid] = int(stat[21]) * os.sysconf("SC_PAGE_SIZE")
    total, todo = 0, [root]
    while todo:
        pid = todo.pop()
        total += rss.get(pid, 0)
        todo += children.get(pid, [])
    return total


def run_child(argv: list[str], timeout: float) -> tuple[float, int, int, str]:
    """Wall seconds, peak tree RSS, exit code and stderr's tail of a child."""
    t0 = time.perf_counter()
    # This checkout's code first, in the child and every process it starts
    # (cluster workers too): an editable install may point elsewhere.
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])))
    proc = subprocess.Popen(argv, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = [0]

    def sample():
        while proc.poll() is None:
            peak[0] = max(peak[0], _tree_rss(proc.pid))
            time.sleep(0.1)

    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    watcher.join()
    return time.perf_counter() - t0, peak[0], proc.returncode, (err or "")[-400:]


CLUSTER_CHILD = """
import sys
from distributed import LocalCluster
from slim_addon.cli.main import main
if __name__ == "__main__":
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None) as c:
        sys.exit(main(sys.argv[1:] + ["--cluster", c.scheduler_address]))
"""


def measure_case(ply: Path, workers: int | None, cluster: bool, tile_points: int | None, out: Path) -> dict:
    args = ["fit", str(ply), "-o", str(out), "-q"]
    if tile_points:
        args += ["--tile-points", str(tile_points)]
    if cluster:
        script = out.with_suffix(".cluster.py")
        script.write_text(CLUSTER_CHILD)
        argv = [sys.executable, str(script), *args]
    else:
        argv = [sys.executable, "-m", "slim_addon", *args, "--workers", str(workers)]
    seconds, peak, code, err = run_child(argv, timeout=4 * 3600)
    row = {"runner": "cluster (2 local workers)" if cluster else f"--workers {workers}", "seconds": round(seconds, 2),
           "peak_mb": round(peak / 2**20), "exit": code}
    if code != 0:
        row["error"] = err.strip().splitlines()[-1] if err.strip() else f"exit {code}"
        return row
    row.update(_quality(ply, out))
    return row


def _quality(ply: Path, model_path: Path) -> dict:
    import numpy as np

    from slim_addon.core.fit import metrics
    from slim_addon.core.formats.model_io import load_model
    from slim_addon.core.formats.scan_stream import binary_ply_layout, read_binary_ply

    model = load_model(model_path)
    p, n = read_binary_ply(ply, binary_ply_layout(ply))
    pick = np.random.default_rng(1).choice(len(p), size=min(MEASURE_POINTS, len(p)), replace=False)
    tol = float(model.metadata["fit"]["tolerance"])
    s = metrics.summarize(metrics.surface_distances(model, p[pick], n[pick], tol))
    tiles = model.metadata["fit"].get("tiles", {}).get("count", 1)
    return {"nodes": model.node_count, "tiles": tiles, "p99": round(s["p99"] / tol, 3),
            "max": round(s["max"] / tol, 3), "unmatched": int(s["unmatched"])}


def measure(sizes, quick: bool, on_row=None) -> list[dict]:
    rows = []
    tile_points = QUICK_TILE_POINTS if quick else None
    compare = sizes[0] if quick else COMPARE_SIZE
    with tempfile.TemporaryDirectory(prefix="slim_scale_") as tmp:
        for n in sizes:
            ply = Path(tmp) / f"pts_{n}.ply"
            sample_scan(n, ply)
            cases = [(2, False)] + ([(1, False), (None, True)] if n == compare else [])
            for workers, cluster in cases:
                row = {"points": n, **measure_case(ply, workers, cluster, tile_points, Path(tmp) / f"m_{n}.slim")}
                print(json.dumps(row), file=sys.stderr, flush=True)
                rows.append(row)
                if on_row is not None:
                    on_row(rows)
            ply.unlink()
    return rows


def block_text(rows: list[dict], stamp: str, quick: bool, machine: str | None = None) -> str:
    where = f" on {machine}" if machine else ""
    lines = [f"Measured {stamp} by `bench/section_scale.py`{' --quick' if quick else ''}{where} (wall seconds on "
             f"a possibly shared machine; peak = resident memory summed over all processes of the fit).", ""]
    # Rows from runs at several commits (--table-from) say which: the fitter
    # may differ between them.
    commits = len({r.get("commit") for r in rows}) > 1
    head = "| points | runner | tiles | nodes | seconds | peak MB | p99 / max (tol) | unmatched |"
    lines += [head + (" commit |" if commits else ""), "|---" * (8 + commits) + "|"]
    for r in rows:
        tail = f" {r.get('commit', '')} |" if commits else ""
        if r.get("exit"):
            lines.append(f"| {r['points']:,} | {r['runner']} | | | {r['seconds']} | {r['peak_mb']:,} | "
                         f"failed: {r.get('error', '')} | |" + tail)
            continue
        lines.append(f"| {r['points']:,} | {r['runner']} | {r['tiles']} | {r['nodes']:,} | {r['seconds']} | "
                     f"{r['peak_mb']:,} | {r['p99']} / {r['max']} | {r['unmatched']} |" + tail)
    base = {(r["points"], r.get("commit")): r for r in rows if r["runner"] == "--workers 2" and not r.get("exit")}
    for r in rows:
        if r["runner"].startswith("cluster") and not r.get("exit") and (r["points"], r.get("commit")) in base:
            b = base[(r["points"], r.get("commit"))]
            lines += ["", f"The cluster run of {r['points']:,} points took {r['seconds']} s against "
                          f"{b['seconds']} s for --workers 2: {r['seconds'] - b['seconds']:+.1f} s of overhead "
                          "(the cluster's start, shipping the package and each tile's points)."]
    return "\n".join(lines)


def run(page, plan, fitted, gpu_device) -> None:
    """bench/report.py's section."""
    from bench.svgplot import Series

    rows = measure(QUICK_SIZES if plan.quick else SIZES, plan.quick)
    page.results["scale"] = rows
    text = block_text(rows, page.stamp, plan.quick)
    page.add("## Scans that outgrow one process", "", text, "")
    ok = [r for r in rows if r["runner"] == "--workers 2" and not r.get("exit")]
    caption = page.caption(page.cpu, "bench/section_scale.py")
    page.plot("scale_seconds", [Series("--workers 2", [(r["points"], r["seconds"]) for r in ok])],
              title="Fit time against points", caption=caption, xlabel="points", ylabel="wall seconds")
    page.plot("scale_memory", [Series("--workers 2", [(r["points"], r["peak_mb"]) for r in ok])],
              title="Peak memory against points", caption=caption, xlabel="points", ylabel="peak MB (all processes)")
    if not plan.quick:
        from slim_verify.docblock import replace_block

        replace_block(DOC, BLOCK, text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", nargs="*", type=int, help="points per case (default: the bench's)")
    ap.add_argument("--quick", action="store_true", help="small tiles on a small scan")
    ap.add_argument("--no-doc", action="store_true", help="do not rewrite docs/SCALING.md's block")
    ap.add_argument("--out", default=str(REPO / "out" / "bench" / "scale.json"), help="the rows, saved after each case")
    ap.add_argument("--table-from", metavar="JSON", nargs="+",
                    help="write the block from saved runs (their rows in order); fit nothing")
    args = ap.parse_args(argv)
    if args.table_from:
        runs = [json.loads(Path(path).read_text()) for path in args.table_from]
        rows = [dict(row, commit=run["commit"]) for run in runs for row in run["rows"]]
        stamp = " and ".join(f"{run['stamp']} at commit {run['commit']}" for run in runs)
        sizes = sorted({row["points"] for row in rows})
        planned = {(n, "--workers 2") for n in SIZES} | {(COMPARE_SIZE, "--workers 1"),
                                                          (COMPARE_SIZE, "cluster (2 local workers)")}
        ran = {(row["points"], row["runner"]) for row in rows} & planned
        partial = "" if ran == planned else (
            f"; {len(ran)} of the {len(planned)} planned cases ran (sizes {', '.join(f'{n:,}' for n in sizes)})")
        text = block_text(rows, stamp + partial, any(run["quick"] for run in runs), runs[0]["machine"])
        print(text)
        if not args.no_doc and not any(run["quick"] for run in runs):
            from slim_verify.docblock import replace_block

            replace_block(DOC, BLOCK, text)
            print(f"rewrote {DOC}'s block '{BLOCK}'")
        return 0
    from bench.machine import cpu_text, load_text
    from bench.section_scans import _commit

    sizes = args.sizes or (QUICK_SIZES if args.quick else SIZES)
    start = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    machine, commit = f"{cpu_text()}, {load_text()} at the start", _commit()
    cases = len(sizes) + (2 if (sizes[0] if args.quick else COMPARE_SIZE) in sizes else 0)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)

    def save(rows):
        tmp = out.with_suffix(".tmp")
        tmp.write_text(json.dumps({"stamp": start, "commit": commit, "machine": machine, "quick": args.quick,
                                   "sizes": list(sizes), "cases": cases, "rows": rows}, indent=1))
        tmp.replace(out)

    rows = measure(sizes, args.quick, on_row=save)
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    text = block_text(rows, stamp, args.quick, machine)
    print(text)
    if not args.no_doc and not args.quick and args.sizes is None:
        from slim_verify.docblock import replace_block

        replace_block(DOC, BLOCK, text)
        print(f"rewrote {DOC}'s block '{BLOCK}'")
    return 0


if __name__ == "__main__":
    sys.exit(main())
