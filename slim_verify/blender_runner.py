"""Run a Python script in a fresh Blender process and read its results back.

bpy keeps global state, so tests that need Blender start one per script:

    run_bpy(script, *args, out_dir=..., venv=VENV50)   # bpy module: VENV50, VENV45 or VENV42
    run_blender(script, *args, out_dir=...)            # a Blender binary, `blender -b`
    run_blender_gui(script, *args, out_dir=...)        # a Blender binary's GUI under Xvfb

The binaries: `blender="4.3"` (the default, Debian trixie's) or
`blender="5.2"` (Debian sid's 5.2 LTS); `gpu_backend="vulkan"` starts
Blender with `--gpu-backend vulkan` (Mesa's lavapipe, 5.2 only here), None
leaves Blender's default (OpenGL on Linux). BINARIES describes each lane.

Inside, the script runs as __main__ with sys.argv = [script, *args], the
repository and tests/ on sys.path (`import slim_addon`, `import blender_side`, whose helpers do the GPU
warm-up, drive a GUI session and take screenshots),
HOME pointing at a fresh folder (a clean Blender profile) and the environment
variable SLIM_OUT naming `out_dir`, where it writes its results (JSON, NPZ,
PNG) for the test to read. Each call returns a BlenderRun; `.check()` fails
the test with the tail of Blender's output when the script failed, `.json()`
reads a result file, `read_ppm` a screenshot.

Each binary lives in a Debian chroot (`make gui-env`: .cache/trixie/root;
`make sid-env`: .cache/sid/root). The repository is bind-mounted read-only at its own
path inside it, out_dir and HOME read-write, /work/shared/scans (as
<repo>/../shared/scans) read-only, so host paths can be passed as
arguments unchanged. `chroot_missing_reason(blender)` says why those runs cannot
happen here (tests skip with it).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
VENV50 = REPO / ".venv"
VENV42 = REPO / ".venv42"
VENV45 = REPO / ".venv45"
SCANS = REPO.parent / "shared" / "scans"
CHROOT_RUN = REPO / "tools" / "chroot_run.sh"
BOOTSTRAP = REPO / "tests" / "blender_bootstrap.py"


@dataclass(frozen=True)
class BlenderBinary:
    """One Blender binary lane: a Debian suite's chroot and its Blender."""

    version: str      # "4.3": what bpy.app.version_string starts with
    suite: str        # the Debian suite the chroot comes from
    make_target: str  # what builds the chroot
    backends: tuple   # the --gpu-backend values tested on it

    @property
    def lane(self) -> str:  # the test-id word: "blender43", "blender52"
        return "blender" + self.version.replace(".", "")

    @property
    def root(self) -> Path:
        return REPO / ".cache" / self.suite / "root"

    @property
    def stamp(self) -> Path:
        return REPO / ".cache" / self.suite / "ready.stamp"

    @property
    def prefs(self) -> Path:
        """Splash-free preferences saved when the chroot was built (make_debian_chroot.sh)."""
        return self.root / "root" / ".config" / "blender"


BINARIES = {
    "4.3": BlenderBinary("4.3", "trixie", "gui-env", ("opengl",)),
    "5.2": BlenderBinary("5.2", "sid", "sid-env", ("opengl", "vulkan")),
}

DEFAULT_TIMEOUT = 300
SCREEN = "1280x800x24"


def shader_cache(where: str) -> Path:
    """Mesa's compiled shaders (llvmpipe, lavapipe), kept across runs in one
    folder per Mesa build: `where` is "host" or a chroot's suite. Each run
    gets a fresh HOME (a clean Blender profile), and in the chroots Mesa then
    caches nothing, so every GUI start compiled its shaders again: measured,
    4.3's start and quit under Xvfb 20 s without the cache and 8 s with it,
    5.2's 15 s and 7 s. Mesa's cache is safe for concurrent processes and
    keyed by the driver's build, so a stale entry is never used."""
    path = REPO / ".cache" / "mesa-shaders" / where
    path.mkdir(parents=True, exist_ok=True)
    return path


@dataclass
class BlenderRun:
    command: list[str]
    returncode: int
    stdout: str
    stderr: str
    out_dir: Path

    def check(self) -> "BlenderRun":
        """Raise AssertionError, with the end of the output, unless exit code 0."""
        if self.returncode != 0:
            raise AssertionError(
                f"Blender run failed with exit code {self.returncode}: {' '.join(self.command)}\n"
                f"--- stdout (tail) ---\n{self.stdout[-4000:]}\n--- stderr (tail) ---\n{self.stderr[-4000:]}"
            )
        return self

    def json(self, name: str = "result.json"):
        path = self.out_dir / name
        if not path.exists():
            raise AssertionError(f"the Blender script wrote no {name}\n--- stderr (tail) ---\n{self.stderr[-4000:]}")
        return json.loads(path.read_text(encoding="utf-8"))


def read_ppm(path) -> np.ndarray:
    """A binary PPM (P6, 8 bit, as blender_side.screenshot writes) as an
    (H, W, 3) uint8 array, row 0 at the top."""
    data = Path(path).read_bytes()
    fields = []
    position = 0
    while len(fields) < 4:  # magic, width, height, maxval; '#' comments skipped
        while data[position:position + 1].isspace():
            position += 1
        if data[position:position + 1] == b"#":
            position = data.index(b"\n", position) + 1
            continue
        end = position
        while not data[end:end + 1].isspace():
            end += 1
        fields.append(data[position:end])
        position = end
    position += 1  # the single whitespace byte before the pixels
    if fields[0] != b"P6" or int(fields[3]) != 255:
        raise ValueError(f"{path}: not an 8-bit binary PPM")
    width, height = int(fields[1]), int(fields[2])
    pixels = np.frombuffer(data, dtype=np.uint8, count=width * height * 3, offset=position)
    return pixels.reshape(height, width, 3)


def venv_missing_reason(venv: Path) -> str | None:
    """None when `venv` has bpy installed, else why not (for pytest.skip)."""
    target = {VENV42: "venv42", VENV45: "venv45"}.get(venv, "venv")
    if not (venv / "bin" / "python").exists():
        return f"{venv.name} not built (run `make {target}`)"
    if not list(venv.glob("lib/python3*/site-packages/bpy/__init__.so")):
        return f"{venv.name} has no bpy"
    if not (venv / ".installed").exists():  # the Makefile's stamp: written last, once bpy imports
        return f"{venv.name} is not finished (run `make {target}`)"
    return None


def chroot_missing_reason(blender: str = "4.3") -> str | None:
    """None when the chroot of Blender `blender` ("4.3" or "5.2") can be used here, else why not."""
    binary = BINARIES[blender]
    if not (binary.stamp.exists() and (binary.root / "usr" / "bin" / "blender").exists()):
        return f"Debian {binary.suite} Blender {blender} chroot not built (run `make {binary.make_target}`)"
    if os.geteuid() != 0:
        return f"the Blender {blender} chroot needs root (mount, chroot)"
    if shutil.which("unshare") is None:
        return "unshare (util-linux) is missing"
    return None


# The bpy module lanes: test-id word -> (venv, version prefix).
BPY_VENVS = {"bpy50": (VENV50, "5.0"), "bpy45": (VENV45, "4.5"), "bpy42": (VENV42, "4.2")}


def bpy_version_prefix(venv: Path) -> str:
    """What bpy.app.version_string starts with in `venv` ("5.0", "4.5", "4.2")."""
    return {path: prefix for path, prefix in BPY_VENVS.values()}[Path(venv)]


def bpy_lane_params():
    """pytest params for a fixture run once per bpy venv: bpy50, then bpy45
    and bpy42 with their markers (which skip when the venv is absent)."""
    import pytest

    return [pytest.param("bpy50"), pytest.param("bpy45", marks=pytest.mark.bpy45),
            pytest.param("bpy42", marks=pytest.mark.bpy42)]


def binary_lane_params(backends: bool = False):
    """pytest params for a fixture run once per Blender binary (its version
    string), or, with backends=True, once per (binary, GPU backend) pair:
    ids blender43, blender52 (or blender43-opengl, blender52-vulkan, ...),
    marked blender_binary and the lane's own marker."""
    import pytest

    params = []
    for version, binary in BINARIES.items():
        marks = [pytest.mark.blender_binary, getattr(pytest.mark, binary.lane)]
        if not backends:
            params.append(pytest.param(version, marks=marks, id=binary.lane))
            continue
        for backend in binary.backends:
            extra = [pytest.mark.vulkan] if backend == "vulkan" else []
            params.append(pytest.param((version, backend), marks=marks + extra, id=f"{binary.lane}-{backend}"))
    return params


def lane_params(bpy: bool = True, binaries: bool = False, backends: bool = False):
    """pytest params for a fixture run once per lane: the bpy venvs
    (bpy_lane_params) and, with binaries=True, the Blender binaries
    (binary_lane_params(backends)). Pass the param to lane_report."""
    return (bpy_lane_params() if bpy else []) + (binary_lane_params(backends) if binaries else [])


def lane_report(lane, script, *args, out_dir, timeout: float = DEFAULT_TIMEOUT, binds=()) -> dict:
    """Run `script` in `lane` (a bpy id "bpy50"/"bpy45"/"bpy42", a binary
    version "4.3"/"5.2", or a (version, backend) pair, as lane_params
    gives them), check that it ran on that Blender version, and return its
    JSON report; skips the calling test when the lane is missing here."""
    import pytest

    if isinstance(lane, str) and lane in BPY_VENVS:
        return bpy_report(lane, script, out_dir, *args)
    version, backend = lane if isinstance(lane, tuple) else (lane, None)
    reason = chroot_missing_reason(version)
    if reason:
        pytest.skip(reason)
    report = run_blender(script, *args, out_dir=out_dir, timeout=timeout, binds=binds, blender=version,
                         gpu_backend=backend).check().json()
    assert report["blender"].startswith(version), report["blender"]
    return report


def bpy_report(version: str, script, out_dir, *args) -> dict:
    """Run `script` (with `args`) in the bpy of `version` ("bpy50", "bpy45"
    or "bpy42"), check that it ran there, and return its JSON report; skips
    the calling test when that venv is missing."""
    import pytest

    venv, prefix = BPY_VENVS[version]
    reason = venv_missing_reason(venv)
    if reason:
        pytest.skip(reason)
    report = run_bpy(script, *args, out_dir=out_dir, venv=venv).check().json()
    assert report["blender"].startswith(prefix), report["blender"]
    return report


def run_bpy(script, *args, out_dir, venv: Path = VENV50, home=None, timeout: float = DEFAULT_TIMEOUT) -> BlenderRun:
    """Run `script` with the bpy module of `venv` (VENV50, VENV45 or VENV42).
    bpy modules take no command line, so no --gpu-backend: they draw with OpenGL."""
    out_dir = _prepare(out_dir)
    command = [str(venv / "bin" / "python"), str(BOOTSTRAP), "--", str(script), *map(str, args)]
    with _home(home) as home_dir:
        env = {
            "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
            "HOME": str(home_dir),
            "LANG": "C.UTF-8",
            "SLIM_REPO": str(REPO),
            "SLIM_OUT": str(out_dir),
            "MESA_SHADER_CACHE_DIR": str(shader_cache("host")),
        }
        return _run(command, env, out_dir, timeout)


def run_blender(script, *args, out_dir, home=None, timeout: float = DEFAULT_TIMEOUT, binds=(),
                blender: str = "4.3", gpu_backend: str | None = None) -> BlenderRun:
    """Run `script` in the chroot's Blender `blender` binary in background mode:
    `blender -b --factory-startup [--gpu-backend B] --python-exit-code 1 --python ...`.
    `binds`: more host folders the script needs, mounted read-only."""
    blender_args = ["blender", "-b", "--factory-startup", *_backend_args(blender, gpu_backend),
                    "--python-exit-code", "1", "--python", str(BOOTSTRAP), "--", str(script), *map(str, args)]
    return _run_in_chroot(blender, blender_args, out_dir, home, timeout, binds, seed_prefs=False)


def run_blender_gui(script, *args, out_dir, blend_file=None, home=None, timeout: float = DEFAULT_TIMEOUT,
                    binds=(), screen: str = SCREEN, blender: str = "4.3",
                    gpu_backend: str | None = None) -> BlenderRun:
    """Run `script` in the chroot's Blender `blender` with its real UI on a virtual
    X screen (xvfb-run). The profile has the splash screen turned off, so the
    window is clear; `blender_side.run_gui_steps` drives the session and
    `blender_side.screenshot` captures the screen. The script must end the
    session (run_gui_steps does) or the run hits `timeout`."""
    blender_args = ["xvfb-run", "-a", "-n", str(_first_display()), "-s", f"-screen 0 {screen}", "blender",
                    *_backend_args(blender, gpu_backend)]
    if blend_file is not None:
        blender_args.append(str(blend_file))
    blender_args += ["--python-exit-code", "1", "--python", str(BOOTSTRAP), "--", str(script), *map(str, args)]
    return _run_in_chroot(blender, blender_args, out_dir, home, timeout, binds, seed_prefs=True)


def _first_display() -> int:
    """Where xvfb-run starts looking for a free X display: its own range of
    ten per pytest-xdist worker (gw0 from 100, gw1 from 110, ...), since two
    xvfb-run -a starting at once can pick the same one."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return 100 + 10 * int(worker.removeprefix("gw") or 0)


def _backend_args(blender: str, gpu_backend: str | None) -> list[str]:
    if gpu_backend is None:
        return []
    if gpu_backend not in BINARIES[blender].backends:
        raise ValueError(f"GPU backend {gpu_backend!r} is not tested on Blender {blender} "
                         f"(tested: {', '.join(BINARIES[blender].backends)})")
    return ["--gpu-backend", gpu_backend]


def _run_in_chroot(blender, blender_args, out_dir, home, timeout, binds, seed_prefs) -> BlenderRun:
    reason = chroot_missing_reason(blender)
    if reason:
        raise RuntimeError(reason)
    binary = BINARIES[blender]
    out_dir = _prepare(out_dir)
    with _home(home) as home_dir:
        if seed_prefs and not (home_dir / ".config" / "blender").exists():
            shutil.copytree(binary.prefs, home_dir / ".config" / "blender")
        cache = shader_cache(binary.suite)
        command = [str(CHROOT_RUN), str(binary.root), "--bind-ro", str(REPO), "--bind", str(out_dir), "--bind", str(home_dir),
                   "--bind", str(cache)]
        if SCANS.is_dir():
            command += ["--bind-ro", str(SCANS)]
        for path in binds:
            command += ["--bind-ro", str(Path(path).resolve())]
        for key, value in (("HOME", home_dir), ("SLIM_REPO", REPO), ("SLIM_OUT", out_dir),
                           ("MESA_SHADER_CACHE_DIR", cache)):
            command += ["--env", f"{key}={value}"]
        command += ["--", *blender_args]
        return _run(command, {"PATH": os.environ.get("PATH", "/usr/sbin:/usr/bin:/sbin:/bin")}, out_dir, timeout)


def _prepare(out_dir) -> Path:
    out_dir = Path(out_dir).resolve()
    out_dir.mkdir(parents=True, exist_ok=True)
    return out_dir


class _home:
    """The given HOME folder, or a temporary one removed afterwards."""

    def __init__(self, home):
        self.given = Path(home).resolve() if home is not None else None

    def __enter__(self) -> Path:
        if self.given is not None:
            self.given.mkdir(parents=True, exist_ok=True)
            return self.given
        self.temp = Path(tempfile.mkdtemp(prefix="slim-home-"))
        return self.temp

    def __exit__(self, *exc):
        if self.given is None:
            shutil.rmtree(self.temp, ignore_errors=True)


def _run(command, env, out_dir, timeout) -> BlenderRun:
    try:
        done = subprocess.run(command, env=env, cwd=str(REPO), capture_output=True, text=True,
                              errors="replace", timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as exc:
        output = exc.stdout or b""
        if isinstance(output, bytes):
            output = output.decode(errors="replace")
        raise AssertionError(f"Blender run exceeded {timeout} s: {' '.join(command)}\n{output[-4000:]}") from None
    return BlenderRun(command, done.returncode, done.stdout, done.stderr, out_dir)


# Tracebacks Blender itself prints that are none of ours, with the reason:
# Debian sid's Blender 5.2.2 has no `cattrs` (sid has no python3-cattrs), so
# its bundled extensions add-on (bl_pkg) fails in register() at start-up;
# installing and enabling extensions still works (tests/test_versions.py).
FOREIGN_TRACEBACKS = ("ModuleNotFoundError: No module named 'cattrs'",)


def tracebacks(output: str) -> list[str]:
    """The Python tracebacks in a Blender run's output, each up to its
    exception line, less the FOREIGN_TRACEBACKS: a test asserting there are
    none fails on every traceback of ours."""
    found = []
    lines = output.splitlines()
    for start, line in enumerate(lines):
        if not line.startswith("Traceback (most recent call last):"):
            continue
        end = start + 1
        while end < len(lines) and (lines[end].startswith(" ") or not lines[end].strip()):
            end += 1
        block = "\n".join(lines[start:end + 1])
        if not any(block.endswith(known) for known in FOREIGN_TRACEBACKS):
            found.append(block)
    return found


def erode_mask(mask, steps: int):
    """A boolean image shrunk by `steps` pixels (4-neighbourhood): what is
    left is `steps` pixels away from any False pixel, for screenshot tests
    that must skip antialiased edges."""
    out = mask.copy()
    for _ in range(steps):
        inner = out.copy()
        inner[1:] &= out[:-1]
        inner[:-1] &= out[1:]
        inner[:, 1:] &= out[:, :-1]
        inner[:, :-1] &= out[:, 1:]
        out = inner
    return out
