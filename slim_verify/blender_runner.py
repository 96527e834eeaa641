"""Run a Python script in a fresh Blender process and read its results back.

bpy keeps global state, so tests that need Blender start one per script:

    run_bpy(script, *args, out_dir=..., venv=VENV50)   # bpy module, 5.0.1 or VENV42
    run_blender(script, *args, out_dir=...)            # Blender 4.3 binary, `blender -b`
    run_blender_gui(script, *args, out_dir=...)        # Blender 4.3 GUI under Xvfb

Inside, the script runs as __main__ with sys.argv = [script, *args], the
repository and tests/ on sys.path (`import slim_addon`, `import blender_side`, whose helpers do the GPU
warm-up, drive a GUI session and take screenshots),
HOME pointing at a fresh folder (a clean Blender profile) and the environment
variable SLIM_OUT naming `out_dir`, where it writes its results (JSON, NPZ,
PNG) for the test to read. Each call returns a BlenderRun; `.check()` fails
the test with the tail of Blender's output when the script failed, `.json()`
reads a result file, `read_ppm` a screenshot.

The 4.3 binary lives in a Debian trixie chroot (`make gui-env`, under
.cache/trixie/root). The repository is bind-mounted read-only at its own
path inside it, out_dir and HOME read-write, /work/shared/scans (as
<repo>/../shared/scans) read-only, so host paths can be passed as
arguments unchanged. `chroot_missing_reason()` says why those runs cannot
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
SCANS = REPO.parent / "shared" / "scans"
CHROOT = REPO / ".cache" / "trixie" / "root"
CHROOT_STAMP = REPO / ".cache" / "trixie" / "ready.stamp"
CHROOT_RUN = REPO / "tools" / "chroot_run.sh"
BOOTSTRAP = REPO / "tests" / "blender_bootstrap.py"
# Splash-free preferences saved when the chroot was built (make_trixie_chroot.sh).
CHROOT_PREFS = CHROOT / "root" / ".config" / "blender"

DEFAULT_TIMEOUT = 300
SCREEN = "1280x800x24"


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
    if not (venv / "bin" / "python").exists():
        return f"{venv.name} not built (run `make {'venv42' if venv == VENV42 else 'venv'}`)"
    if not list(venv.glob("lib/python3*/site-packages/bpy/__init__.so")):
        return f"{venv.name} has no bpy"
    return None


def chroot_missing_reason() -> str | None:
    """None when the Blender 4.3 chroot can be used here, else why not."""
    if not (CHROOT_STAMP.exists() and (CHROOT / "usr" / "bin" / "blender").exists()):
        return "Debian trixie Blender 4.3 chroot not built (run `make gui-env`)"
    if os.geteuid() != 0:
        return "the Blender 4.3 chroot needs root (mount, chroot)"
    if shutil.which("unshare") is None:
        return "unshare (util-linux) is missing"
    return None


BPY_VENVS = {"bpy50": (VENV50, "5.0"), "bpy42": (VENV42, "4.2")}


def bpy_report(version: str, script, out_dir, *args) -> dict:
    """Run `script` (with `args`) in the bpy of `version` ("bpy50" or
    "bpy42"), check that it ran there, and return its JSON report; skips the
    calling test when that venv is missing."""
    import pytest

    venv, prefix = BPY_VENVS[version]
    reason = venv_missing_reason(venv)
    if reason:
        pytest.skip(reason)
    report = run_bpy(script, *args, out_dir=out_dir, venv=venv).check().json()
    assert report["blender"].startswith(prefix), report["blender"]
    return report


def run_bpy(script, *args, out_dir, venv: Path = VENV50, home=None, timeout: float = DEFAULT_TIMEOUT) -> BlenderRun:
    """Run `script` with the bpy module of `venv` (VENV50 or VENV42)."""
    out_dir = _prepare(out_dir)
    command = [str(venv / "bin" / "python"), str(BOOTSTRAP), "--", str(script), *map(str, args)]
    with _home(home) as home_dir:
        env = {
            "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
            "HOME": str(home_dir),
            "LANG": "C.UTF-8",
            "SLIM_REPO": str(REPO),
            "SLIM_OUT": str(out_dir),
        }
        return _run(command, env, out_dir, timeout)


def run_blender(script, *args, out_dir, home=None, timeout: float = DEFAULT_TIMEOUT, binds=()) -> BlenderRun:
    """Run `script` in the chroot's Blender 4.3 binary in background mode:
    `blender -b --factory-startup --python-exit-code 1 --python ...`.
    `binds`: more host folders the script needs, mounted read-only."""
    blender_args = ["blender", "-b", "--factory-startup", "--python-exit-code", "1",
                    "--python", str(BOOTSTRAP), "--", str(script), *map(str, args)]
    return _run_in_chroot(blender_args, out_dir, home, timeout, binds, seed_prefs=False)


def run_blender_gui(script, *args, out_dir, blend_file=None, home=None, timeout: float = DEFAULT_TIMEOUT,
                    binds=(), screen: str = SCREEN) -> BlenderRun:
    """Run `script` in the chroot's Blender 4.3 with its real UI on a virtual
    X screen (xvfb-run). The profile has the splash screen turned off, so the
    window is clear; `blender_side.run_gui_steps` drives the session and
    `blender_side.screenshot` captures the screen. The script must end the
    session (run_gui_steps does) or the run hits `timeout`."""
    blender_args = ["xvfb-run", "-a", "-s", f"-screen 0 {screen}", "blender"]
    if blend_file is not None:
        blender_args.append(str(blend_file))
    blender_args += ["--python-exit-code", "1", "--python", str(BOOTSTRAP), "--", str(script), *map(str, args)]
    return _run_in_chroot(blender_args, out_dir, home, timeout, binds, seed_prefs=True)


def _run_in_chroot(blender_args, out_dir, home, timeout, binds, seed_prefs) -> BlenderRun:
    reason = chroot_missing_reason()
    if reason:
        raise RuntimeError(reason)
    out_dir = _prepare(out_dir)
    with _home(home) as home_dir:
        if seed_prefs and not (home_dir / ".config" / "blender").exists():
            shutil.copytree(CHROOT_PREFS, home_dir / ".config" / "blender")
        command = [str(CHROOT_RUN), str(CHROOT), "--bind-ro", str(REPO), "--bind", str(out_dir), "--bind", str(home_dir)]
        if SCANS.is_dir():
            command += ["--bind-ro", str(SCANS)]
        for path in binds:
            command += ["--bind-ro", str(Path(path).resolve())]
        for key, value in (("HOME", home_dir), ("SLIM_REPO", REPO), ("SLIM_OUT", out_dir)):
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
