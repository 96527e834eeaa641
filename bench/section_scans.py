"""Every scan in ../shared/scans fitted at the default tolerance: one table
of what an artist can trust (issue 19), on the bench page and in
docs/FITTING.md's generated block "scans (bench/section_scans.py)".

    .venv/bin/python -m bench.section_scans [--scans bunny/bun_zipper.ply feline.obj [--doc]]
        [--resolution 256] [--out out/bench/scans.json] [--no-doc] [--timeout 1800]
    .venv/bin/python -m bench.section_scans --table-from out/bench/scans.json

The JSON is rewritten after every scan, so a long run that stops keeps its
rows; --table-from writes the block from such a file (a run made in another
checkout at a fixed commit, while this one changes).

Also a section of bench/report.py (NEEDS_GPU = False, run(page, plan,
fitted, gpu_device)): `make bench` writes the same table.  Each scan is
fitted in a fresh child process (FitOptions() defaults: tolerance 1e-3 of
the diagonal).  Columns:

  seconds   the fit's CPU seconds (process time: the machine may be shared)
  nodes     all nodes of the hierarchy
  p99, max  every input point's distance to the RENDERED surface along its
            normal line (core/fit/metrics.surface_distances), in tolerances;
            the max is the worst point of the fit report
  unmatched points with no surface within 32 tolerances along their line
  pinholes  background pixels seen through the surface over the 14 standard
            views (slim_verify/quality.pinholes, the function the GPU checks
            use too) at RESOLUTION^2, CPU reference renderer
  jump      the fit's neighbouring-pixel normal jump (p99.9, degrees) over
            the same figure of the scan's own normals at the same pixels
            (slim_verify/quality): above 1 the fit shades less smoothly than
            its scan
  bar       "ok" where max <= 1 tolerance, no point unmatched and (closed
            scans) no pinhole; else what misses it
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent

NEEDS_GPU = False
SCANS_DIR = REPO.parent / "shared" / "scans"
DOC = REPO / "docs" / "FITTING.md"
BLOCK = "scans (bench/section_scans.py)"
RESOLUTION = 256
SUFFIXES = (".ply", ".obj", ".off", ".stl", ".glb", ".gltf", ".xyz", ".pts")
QUICK_SCANS = ("bunny/bun_zipper_res3.ply", "feline.obj")


def all_scans() -> list[str]:
    """Every scan file under ../shared/scans, relative names, sorted."""
    if not SCANS_DIR.is_dir():
        return []
    return sorted(str(p.relative_to(SCANS_DIR)) for p in SCANS_DIR.rglob("*")
                  if p.is_file() and p.suffix.lower() in SUFFIXES)


def is_closed(faces) -> bool:
    """A mesh whose every edge has exactly two faces."""
    import numpy as np

    if faces is None or len(faces) == 0:
        return False
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e[:, 0].astype(np.int64) * (int(faces.max()) + 1) + e[:, 1], return_counts=True)
    return bool(np.all(counts == 2))


def scan_row(name: str, resolution: int = RESOLUTION) -> dict:
    """Fit one scan and measure it (runs in the calling process)."""
    from slim_addon.core.fit import FitOptions, fit_scan, metrics
    from slim_addon.core.fit.normals import estimate_normals
    from slim_addon.core.formats.scan_io import load_scan
    from slim_verify.quality import view_figures

    scan = load_scan(SCANS_DIR / name)
    c0 = time.process_time()
    model = fit_scan(scan, FitOptions())
    cpu = time.process_time() - c0
    fit = model.metadata["fit"]
    tol = float(fit["tolerance"])
    normals = scan.normals
    if normals is None:
        normals, _ = estimate_normals(scan.points)
    d = metrics.surface_distances(model, scan.points, normals, tol)
    s = metrics.summarize(d, scan.points)
    views = view_figures(model, scan.points, normals, scan.faces if scan.is_mesh else None, resolution)
    holes, jf, js = views["pinholes"], views["jump_fit"], views["jump_scan"]
    closed = is_closed(scan.faces)
    row = {"scan": name, "points": int(len(scan.points)), "kind": "closed mesh" if closed else (
        "open mesh" if scan.is_mesh else "cloud"), "seconds": round(cpu, 2), "nodes": model.node_count,
        "p99": s["p99"] / tol, "max": s["max"] / tol, "unmatched": s["unmatched"], "worst": s.get("worst"),
        "pinholes": holes, "jump_fit": jf, "jump_scan": js, "jump_ratio": jf / js if js > 0 else float("inf"),
        "outliers": fit.get("outliers", {}).get("points", 0)}
    row["bar"] = verdict(row)
    return row


def verdict(row: dict) -> str:
    """'ok', or what misses the bar and where."""
    miss = []
    if row["max"] > 1.0 + 1e-6:
        w = row.get("worst") or {}
        where = ", ".join(f"{v:.4g}" for v in w.get("position", []))
        miss.append(f"max {row['max']:.2f} tol at ({where})")
    if row["unmatched"]:
        miss.append(f"{row['unmatched']} points unmatched (a hole or lost thin part)")
    if row["kind"] == "closed mesh" and row["pinholes"]:
        miss.append(f"{row['pinholes']} pinhole pixels")
    return "ok" if not miss else "; ".join(miss)


TIMEOUT_S = 1800   # one scan's wall-clock limit: a row that says so, not a stalled bench


def _child(name: str, resolution: int, queue) -> None:
    try:
        queue.put(scan_row(name, resolution))
    except Exception as exc:  # a scan that cannot be fitted is a row that says so
        queue.put({"scan": name, "error": f"{type(exc).__name__}: {exc}"})


def measure(names, resolution: int = RESOLUTION, progress=print, timeout: float = TIMEOUT_S,
            on_row=None) -> list[dict]:
    """scan_row for each scan, each in a fresh child process; on_row(rows)
    after each one."""
    import queue as queue_mod

    ctx = mp.get_context("spawn")
    rows = []
    for name in names:
        progress(f"  scan {name}")
        queue = ctx.Queue()
        proc = ctx.Process(target=_child, args=(name, resolution, queue))
        proc.start()
        try:
            row = queue.get(timeout=timeout)
        except queue_mod.Empty:
            proc.kill()
            row = {"scan": name, "error": f"stopped after {timeout:.0f} s (--timeout)"}
        finally:
            proc.join()
        rows.append(row)
        if on_row is not None:
            on_row(rows)
    return rows


def table_lines(rows: list[dict], resolution: int) -> list[str]:
    head = ["scan", "kind", "points", "CPU s", "nodes", "p99 (tol)", "max (tol)", "unmatched",
            f"pinholes (14 x {resolution}²)", "normal jump fit / scan (°)", "bar"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if "error" in r:
            out.append(f"| {r['scan']} | - | - | - | - | - | - | - | - | - | fails: {r['error']} |")
            continue
        out.append(f"| {r['scan']} | {r['kind']} | {r['points']:,} | {r['seconds']:.1f} | {r['nodes']:,} | "
                   f"{r['p99']:.2f} | {r['max']:.2f} | {r['unmatched']} | {r['pinholes']} | "
                   f"{r['jump_fit']:.1f} / {r['jump_scan']:.1f} | {r['bar']} |")
    return out


def block_text(rows: list[dict], resolution: int, stamp: str, machine: str | None = None) -> str:
    ok = sum(1 for r in rows if r.get("bar") == "ok")
    total = len(all_scans())
    some = "" if len(rows) >= total else f" (only {len(rows)} of the {total} scans were run: `--scans`)"
    where = f", {machine}" if machine else ""
    return "\n".join([f"Written by `bench/section_scans.py` on {stamp}{where}{some}; {ok} of {len(rows)} scans "
                      "meet the bar (max <= 1 tolerance, nothing unmatched, no pinhole on a closed scan).", "",
                      *table_lines(rows, resolution)])


def run(page, plan, fitted, gpu_device) -> None:
    """bench/report.py's section: every scan (two with --quick)."""
    names = list(QUICK_SCANS) if plan.quick else all_scans()
    resolution = 128 if plan.quick else RESOLUTION
    rows = measure(names, resolution)
    page.add("## Every scan at the default tolerance", "", block_text(rows, resolution, page.stamp), "")
    if not plan.quick:
        from slim_verify.docblock import replace_block

        replace_block(DOC, BLOCK, block_text(rows, resolution, page.stamp))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scans", nargs="*", help="names under ../shared/scans (default: all)")
    ap.add_argument("--resolution", type=int, default=RESOLUTION)
    ap.add_argument("--out", default=str(REPO / "out" / "bench" / "scans.json"))
    ap.add_argument("--no-doc", action="store_true", help="do not rewrite docs/FITTING.md's block")
    ap.add_argument("--doc", action="store_true", help="rewrite the block even for a --scans subset (it says so)")
    ap.add_argument("--timeout", type=float, default=TIMEOUT_S, help="one scan's wall-clock limit, seconds")
    ap.add_argument("--table-from", metavar="JSON", help="write the table from a saved run's rows; fit nothing")
    args = ap.parse_args(argv)
    if args.table_from:
        saved = json.loads(Path(args.table_from).read_text())
        rows, stamp, resolution = saved["rows"], saved["stamp"], saved["resolution"]
        names = [r["scan"] for r in rows]
        text = block_text(rows, resolution, stamp + f" at commit {saved.get('commit', '?')}", saved.get("machine"))
    else:
        names = args.scans or all_scans()
        if not names:
            print(f"no scans under {SCANS_DIR}", file=sys.stderr)
            return 1
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        start = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        commit = _commit()
        from bench.machine import cpu_text, load_text

        machine = f"{cpu_text()}, {load_text()} at the start"

        def save(rows):
            tmp = out.with_suffix(".tmp")
            tmp.write_text(json.dumps({"stamp": start, "commit": commit, "resolution": args.resolution,
                                       "machine": machine, "rows": rows}, indent=1, default=str))
            tmp.replace(out)

        rows = measure(names, args.resolution, timeout=args.timeout, on_row=save)
        stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        text = block_text(rows, args.resolution, stamp, machine)
    print(text)
    if not args.no_doc and (args.scans is None or args.doc or len(names) >= len(all_scans())):
        from slim_verify.docblock import replace_block

        replace_block(DOC, BLOCK, text)
        print(f"rewrote {DOC}'s block '{BLOCK}'")
    return 0


def _commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "?"


if __name__ == "__main__":
    sys.exit(main())
