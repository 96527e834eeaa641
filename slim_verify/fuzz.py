"""Mutation fuzzer for the model readers and the scan readers (issue 8).

    .venv/bin/python -m slim_verify.fuzz [--cases 100000] [--seed 0] [--kinds slim,slim2t,scan]
                                   [--time-limit 10] [--memory-mb 64] [--no-trace | --trace-every K]
                                   [--write PAGE]

`make fuzz` runs the 100,000 cases and writes the summary into the
generated block of docs/STABILITY.md (--write).

Each case takes a valid seed file (.slim and .slim2t models of a few sizes;
PLY ascii/binary, OBJ, STL ascii/binary, OFF, XYZ scans), applies one
random mutation (fuzz_cases.mutate: bit flips, overwritten, cut,
inserted, deleted and duplicated runs, interesting int32 values at aligned
offsets; .slim mutations get fresh checksums half of the time so they
reach the parser) and reads it:

- models with io.model_from_bytes: only a clean SlimFormatError may come
  out (one the reader raised itself: a SlimReaderBug, a bare error that
  escaped a reader, is counted as "reader bug" and fails the run); a
  file that still decodes is rendered (16 x 16, reference ray caster,
  float64 buffers), which may only give finite buffers or a clean SlimError;
- scans with scan_io.load_scan from a file: only SlimInputError.

Every case runs under a wall-clock limit (SIGALRM; a case past it is a
hang) and, unless --no-trace, tracemalloc (every case, or with
--trace-every K every K-th): its peak allocation must stay
below --memory-mb plus 64 x the file size (the readers check header counts
against the file size before allocating). The .slim header's values are
also edited one by one (fuzz_cases.header_text_mutations). Prints a
summary; exit 1 on any failure. tests/test_fuzz.py runs a few thousand
cases through `run`.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
import tracemalloc
import warnings
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from .fuzz_cases import header_text_mutations, mutate, quadric_model, small_model
from slim_addon.core.formats import slim as format_slim, slim2t as format_slim2t
from slim_addon.core.render import raycast
from . import shapes
from slim_addon.core.render.camera import Camera
from slim_addon.core.errors import SlimError, SlimFormatError, SlimInputError, SlimReaderBug
from slim_addon.core.formats.model_io import model_from_bytes
from slim_addon.core.formats.scan_io import load_scan

KINDS = ("slim", "slim2t", "scan")
# Share of the cases per kind (scans are slower: file I/O and trimesh).
SHARES = {"slim": 0.45, "slim2t": 0.35, "scan": 0.20}
MEMORY_PER_BYTE = 64
READER_BUG = "reader bug"  # the outcome of a SlimReaderBug (also a failure)
BLOCK_NAME = "make fuzz (python -m slim_verify.fuzz --write docs/STABILITY.md)"


@dataclass(frozen=True)
class Seed:
    kind: str  # "slim", "slim2t" or "scan"
    name: str
    ext: str  # file extension (".slim", ".ply", ...)
    data: bytes


@dataclass
class FuzzReport:
    cases: int = 0
    outcomes: Counter = field(default_factory=Counter)  # (kind, "read" | "rendered" | error type)
    failures: list = field(default_factory=list)  # (kind, seed name, case index, what)
    traced_cases: int = 0  # cases run under tracemalloc
    peak_bytes: int = 0  # largest tracemalloc peak of one case
    peak_ratio: float = 0.0  # largest peak / file size
    slowest: float = 0.0  # seconds
    slowest_case: str = ""
    seconds: float = 0.0
    max_rss_mb: float = 0.0
    rss_mb: tuple = (0.0, 0.0)  # resident set size before and after the cases

    @property
    def ok(self) -> bool:
        return not self.failures


class _Timeout(BaseException):
    """Raised by SIGALRM inside a case (a BaseException, so the readers'
    `except Exception` safety nets cannot swallow it)."""


def _on_alarm(signum, frame):
    raise _Timeout()


# ------------------------------------------------------------------ seeds
def model_seeds() -> list[Seed]:
    small = small_model()
    sphere = shapes.sphere(n_nodes=60, levels=2)
    quad = quadric_model()
    planes = shapes.plane_patches(cells=2)
    out = [Seed("slim", "small .slim", ".slim", format_slim.encode(small)),
           Seed("slim", "sphere .slim", ".slim", format_slim.encode(sphere)),
           Seed("slim2t", "small .slim2t", ".slim2t", format_slim2t.encode(quad)),
           Seed("slim2t", "sphere .slim2t", ".slim2t", format_slim2t.encode(sphere)),
           Seed("slim2t", "planes .slim2t", ".slim2t", format_slim2t.encode(planes))]
    unoriented = quad.copy()
    unoriented.oriented = False
    out.append(Seed("slim2t", "unoriented .slim2t", ".slim2t", format_slim2t.encode(unoriented)))
    return out


def scan_seeds() -> list[Seed]:
    """Small valid scans in every format the scan reader takes."""
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=1)
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(40, 3))
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    ascii_ply = ["ply", "format ascii 1.0", f"element vertex {len(pts)}"]
    ascii_ply += [f"property float {p}" for p in ("x", "y", "z", "nx", "ny", "nz")] + ["end_header"]
    ascii_ply += [" ".join(f"{v:.6g}" for v in row) for row in np.hstack([pts, nrm])]
    xyz = "\n".join(" ".join(f"{v:.6g}" for v in row) for row in np.hstack([pts, nrm]))

    def export(mesh, file_type) -> bytes:
        data = mesh.export(file_type=file_type)
        return data.encode() if isinstance(data, str) else bytes(data)

    return [Seed("scan", "ascii PLY points", ".ply", ("\n".join(ascii_ply) + "\n").encode()),
            Seed("scan", "binary PLY mesh", ".ply", export(ico, "ply")),
            Seed("scan", "OBJ mesh", ".obj", export(ico, "obj")),
            Seed("scan", "binary STL", ".stl", export(ico, "stl")),
            Seed("scan", "ascii STL", ".stl", export(ico, "stl_ascii")),
            Seed("scan", "OFF mesh", ".off", export(ico, "off")),
            Seed("scan", "XYZ points", ".xyz", (xyz + "\n").encode())]


# ------------------------------------------------------------------ cases
def _read_model(data: bytes, ext: str, name: str) -> str:
    try:
        model = model_from_bytes(data, ext, name)
    except SlimReaderBug:
        raise  # a failure of its own (run counts it as "reader bug")
    except SlimFormatError:
        return "SlimFormatError"
    # Still a valid model: the reference must draw it without NaN.
    try:
        lo, hi = model.bounds()
        radius = 0.5 * float(np.linalg.norm(hi - lo))
        cam = Camera.framing(0.5 * (lo + hi), radius, 16, 16)
        with np.errstate(all="ignore"):  # float64: a float32 file's values cannot overflow it
            buffers = raycast.render(model, cam, dtype=np.float64)
    except SlimError:
        return "rendered: SlimError"
    bad = [k for k, v in buffers.items() if k != "depth" and not np.all(np.isfinite(v))]
    if bad or not np.all(np.isfinite(buffers["depth"][buffers["mask"]])):
        raise AssertionError(f"rendering the decoded model gave non-finite {bad or 'depth'}")
    return "rendered"


def _read_scan(data: bytes, ext: str, folder: str, index: int) -> str:
    path = os.path.join(folder, f"case{index % 4}{ext}")
    with open(path, "wb") as fh:
        fh.write(data)
    try:
        load_scan(path)
    except SlimInputError:
        return "SlimInputError"
    return "read"


def _run_one(seed: Seed, data: bytes, index: int, folder: str) -> str:
    if seed.kind == "scan":
        return _read_scan(data, seed.ext, folder, index)
    return _read_model(data, seed.ext, f"{seed.name} #{index}")


def iter_cases(n_cases: int, seed: int = 0, kinds=KINDS):
    """(seed file, mutated bytes) of n_cases cases, deterministic in seed and
    made one at a time (memory stays flat however many): first the .slim
    header edits (up to a quarter of the .slim share), then random
    mutations, each of a kind drawn by SHARES and a seed file of that kind."""
    rng = np.random.default_rng(seed)
    seeds = [s for s in model_seeds() + (scan_seeds() if "scan" in kinds else []) if s.kind in kinds]
    pools = [[s for s in seeds if s.kind == kind] for kind in kinds]
    shares = np.array([SHARES[kind] for kind in kinds])
    shares /= shares.sum()
    made = 0
    if "slim" in kinds:
        slim = pools[kinds.index("slim")][0]
        edits = header_text_mutations(slim.data)[:int(n_cases * shares[kinds.index("slim")] / 4)]
        for data in edits[:n_cases]:
            yield slim, data
        made = min(len(edits), n_cases)
    for _ in range(made, n_cases):
        pool = pools[int(rng.choice(len(kinds), p=shares))]
        s = pool[int(rng.integers(len(pool)))]
        yield s, mutate(s.data, rng, s.ext)


def plan(n_cases: int, seed: int = 0, kinds=KINDS) -> list[tuple[Seed, bytes]]:
    return list(iter_cases(n_cases, seed, kinds))


def run(n_cases: int, seed: int = 0, kinds=KINDS, time_limit: float = 10.0, memory_mb: float = 64.0,
        trace_memory: bool = True, trace_every: int = 1, progress=None) -> FuzzReport:
    """Run n_cases cases; see the module docstring for what is checked.
    trace_every: with trace_memory, every k-th case runs under tracemalloc
    (which makes a case about six times slower); the others check errors
    and hangs only."""
    if trace_every < 1:
        raise ValueError(f"trace_every must be at least 1, got {trace_every}")
    report = FuzzReport()
    cases = iter_cases(n_cases, seed, kinds)
    t_start = time.perf_counter()
    old_handler = signal.signal(signal.SIGALRM, _on_alarm)
    with tempfile.TemporaryDirectory(prefix="slim_fuzz_") as folder, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # hostile bytes make numpy and trimesh warn; only errors count
        if "scan" in kinds:  # first trimesh use imports its loaders: not a case's memory
            _read_scan(scan_seeds()[1].data, ".ply", folder, 0)
        rss_start = _rss_mb()
        try:
            for index, (seed_file, data) in enumerate(cases):
                traced = trace_memory and index % trace_every == 0
                if traced:
                    tracemalloc.start()
                t0 = time.perf_counter()
                signal.setitimer(signal.ITIMER_REAL, time_limit)
                try:
                    outcome = _run_one(seed_file, data, index, folder)
                except _Timeout:
                    outcome = None
                    report.failures.append((seed_file.kind, seed_file.name, index,
                                            f"still running after {time_limit} s"))
                except BaseException as exc:  # anything but the clean error is a finding
                    if isinstance(exc, KeyboardInterrupt):
                        raise
                    outcome = READER_BUG if isinstance(exc, SlimReaderBug) else None
                    report.failures.append((seed_file.kind, seed_file.name, index,
                                            f"{type(exc).__name__}: {str(exc)[:200]}"))
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                seconds = time.perf_counter() - t0
                if seconds > report.slowest:
                    report.slowest, report.slowest_case = seconds, f"{seed_file.name} #{index}"
                if traced:
                    peak = tracemalloc.get_traced_memory()[1]
                    tracemalloc.stop()
                    report.traced_cases += 1
                    report.peak_bytes = max(report.peak_bytes, peak)
                    report.peak_ratio = max(report.peak_ratio, peak / max(len(data), 1))
                    limit = memory_mb * 2 ** 20 + MEMORY_PER_BYTE * len(data)
                    if peak > limit:
                        report.failures.append((seed_file.kind, seed_file.name, index,
                                                f"allocated {peak / 2 ** 20:.1f} MB for a {len(data)}-byte file"))
                if outcome is not None:
                    report.outcomes[(seed_file.kind, outcome)] += 1
                report.cases += 1
                if progress is not None and (index + 1) % 5000 == 0:
                    progress(report)
        finally:
            if tracemalloc.is_tracing():
                tracemalloc.stop()
            signal.signal(signal.SIGALRM, old_handler)
        report.rss_mb = (rss_start, _rss_mb())
    report.seconds = time.perf_counter() - t_start
    try:
        import resource

        report.max_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    except ImportError:  # pragma: no cover - not on Linux
        pass
    return report


def _rss_mb() -> float:
    """Current resident set size (Linux; 0 elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20
    except (OSError, ValueError, IndexError):
        return 0.0


def summary(report: FuzzReport) -> str:
    lines = [f"{report.cases} cases in {report.seconds:.1f} s "
             f"({1e3 * report.seconds / max(report.cases, 1):.2f} ms each), {len(report.failures)} failures"]
    for kind in KINDS:
        got = {o: c for (k, o), c in sorted(report.outcomes.items()) if k == kind}
        if got:
            lines.append(f"  {kind:7s} " + ", ".join(f"{o}: {c}" for o, c in got.items()))
    lines.append(f"  largest allocation of one case {report.peak_bytes / 2 ** 20:.2f} MB "
                 f"(at most {report.peak_ratio:.1f} x its file size; {report.traced_cases} cases traced)")
    lines.append(f"  resident memory {report.rss_mb[0]:.0f} MB before, {report.rss_mb[1]:.0f} MB after "
                 f"(max {report.max_rss_mb:.0f} MB)")
    lines.append(f"  slowest case {report.slowest * 1e3:.1f} ms ({report.slowest_case})")
    for kind, name, index, what in report.failures[:20]:
        lines.append(f"  FAIL {kind} {name} #{index}: {what}")
    if len(report.failures) > 20:
        lines.append(f"  ... and {len(report.failures) - 20} more")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", type=int, default=100_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--kinds", default=",".join(KINDS))
    parser.add_argument("--time-limit", type=float, default=10.0, help="seconds per case")
    parser.add_argument("--memory-mb", type=float, default=64.0, help="allocation allowed per case, plus 64 x its size")
    parser.add_argument("--no-trace", action="store_true", help="skip tracemalloc (about six times as fast)")
    parser.add_argument("--trace-every", type=int, default=1, metavar="K",
                        help="trace the memory of every K-th case only (default: every case)")
    parser.add_argument("--write", metavar="PAGE",
                        help=f"also rewrite the generated block '{BLOCK_NAME}' of PAGE with the summary")
    args = parser.parse_args(argv)
    kinds = tuple(k for k in args.kinds.split(",") if k)
    if not kinds or any(k not in KINDS for k in kinds):
        parser.error(f"--kinds must be among {','.join(KINDS)}")
    if args.trace_every < 1:
        parser.error("--trace-every must be at least 1")
    report = run(args.cases, args.seed, kinds, args.time_limit, args.memory_mb, not args.no_trace,
                 args.trace_every, progress=lambda r: print(f"  ... {r.cases} cases, {len(r.failures)} failures", flush=True))
    print(summary(report))
    if args.write:
        from .docblock import replace_block

        command = f"python -m slim_verify.fuzz --cases {args.cases} --seed {args.seed}" + (
            " --no-trace" if args.no_trace else "") + (
            f" --trace-every {args.trace_every}" if args.trace_every != 1 else "")
        replace_block(args.write, BLOCK_NAME, f"`{command}`:\n\n" + _indent(summary(report)))
    return 0 if report.ok else 1


def _indent(text: str) -> str:
    return "\n".join("    " + line for line in text.splitlines())


if __name__ == "__main__":
    sys.exit(main())
