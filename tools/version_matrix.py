"""The README's table of tested Blender versions and GPU backends, built from
a pytest run: each row is one lane (a bpy module venv, or a Blender binary
in `blender -b` or its GUI under Xvfb, with a GPU backend), and its cell
says how many of the lane's tests passed, failed or were skipped (with the
skip reason) in that run. Lanes that cannot run on this machine at all are
rows too, with the recorded reason.

    .venv/bin/python tools/version_matrix.py                  # run the lanes' tests, print the table
    .venv/bin/python tools/version_matrix.py --junit FILE...  # read finished runs instead
    .venv/bin/python tools/version_matrix.py --write README.md

`make version-matrix` runs the lanes' tests (tests/test_versions.py,
tests/test_blender_gui.py, tests/test_blender_runner.py) and rewrites the
README block `<!-- BEGIN generated: make version-matrix -->`. A test belongs
to a lane by its parametrize id (bpy50, bpy45, bpy42, blender43-opengl,
blender52-vulkan, ...), which slim_verify/blender_runner.py gives every lane.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from slim_verify import docblock

REPO = Path(__file__).resolve().parent.parent
BLOCK = "make version-matrix"
MATRIX_TESTS = ("tests/test_versions.py", "tests/test_blender_gui.py", "tests/test_blender_runner.py")
GUI_FILES = ("test_blender_gui", "test_walkthrough")
GUI_NAMES = ("under_xvfb", "in_the_ui")  # GUI tests in other files


def is_gui(case) -> bool:
    return case.file in GUI_FILES or any(word in case.name for word in GUI_NAMES)


@dataclass(frozen=True)
class Lane:
    blender: str    # what the table's first column says
    build: str      # where that Blender comes from
    backend: str
    mode: str       # "module", "-b" or "GUI"
    ids: tuple      # parametrize ids that mark the lane's tests
    gui: bool       # its tests are the GUI modules' (else every other file)
    never: str = ""  # why it cannot run here at all (no tests then)


LANES = (
    Lane("5.0.1", "bpy module (`.venv`)", "OpenGL", "module", ("bpy50",), False),
    Lane("4.5 LTS", "bpy module (`.venv45`)", "OpenGL", "module", ("bpy45",), False),
    Lane("4.5 LTS", "bpy module (`.venv45`)", "Vulkan", "module", (), False,
         "bpy modules take no command line, so no `--gpu-backend`"),
    Lane("4.2 LTS", "bpy module (`.venv42`)", "OpenGL", "module", ("bpy42",), False),
    Lane("4.3", "Debian trixie binary", "OpenGL", "-b", ("blender43-opengl", "blender43"), False),
    Lane("4.3", "Debian trixie binary", "OpenGL", "GUI", ("blender43-opengl", "blender43"), True),
    Lane("5.2 LTS", "Debian sid binary", "OpenGL", "-b", ("blender52-opengl", "blender52"), False),
    Lane("5.2 LTS", "Debian sid binary", "OpenGL", "GUI", ("blender52-opengl", "blender52"), True),
    Lane("5.2 LTS", "Debian sid binary", "Vulkan (lavapipe)", "-b", ("blender52-vulkan",), False),
    Lane("5.2 LTS", "Debian sid binary", "Vulkan (lavapipe)", "GUI", ("blender52-vulkan",), True),
    Lane("any", "macOS", "Metal", "-", (), False, "needs a Mac; see docs/BACKENDS.md"),
)


@dataclass(frozen=True)
class Case:
    file: str       # module name, e.g. "test_versions"
    name: str       # test name with its parametrize id
    outcome: str    # "passed", "failed" or "skipped"
    reason: str = ""


def read_junit(path) -> list[Case]:
    cases = []
    for case in ET.parse(path).getroot().iter("testcase"):
        file = case.get("classname", "").split(".")[-1]
        outcome, reason = "passed", ""
        for child in case:
            if child.tag in ("failure", "error"):
                outcome = "failed"
            elif child.tag == "skipped":
                outcome, reason = "skipped", (child.get("message") or "").removeprefix("Skipped: ")
        cases.append(Case(file, case.get("name", ""), outcome, reason))
    return cases


BACKEND_WORDS = ("opengl", "vulkan")


def id_tokens(name: str) -> list[str]:
    """The '-'-separated words of a test's parametrize id:
    test_x[blender52-vulkan-PERSP] -> ['blender52', 'vulkan', 'PERSP']."""
    match = re.search(r"\[(.*)\]$", name)
    return match.group(1).split("-") if match else []


def in_lane(lane: Lane, name: str) -> bool:
    """Whether the test `name` ran in `lane`: its id holds the lane's id
    (blender52-vulkan), or the bare binary id (blender43, no backend word
    after it) for the lanes that default to OpenGL."""
    tokens = id_tokens(name)
    for lane_id in lane.ids:
        want = lane_id.split("-")
        for i in range(len(tokens) - len(want) + 1):
            if tokens[i:i + len(want)] != want:
                continue
            after = tokens[i + len(want)] if i + len(want) < len(tokens) else ""
            if len(want) > 1 or lane_id.startswith("bpy") or after not in BACKEND_WORDS:
                return True
    return False


def cases_of(lane: Lane, cases: list[Case]) -> list[Case]:
    return [case for case in cases if is_gui(case) == lane.gui and in_lane(lane, case.name)]


def cell(lane: Lane, cases: list[Case]) -> str:
    if lane.never:
        return f"not run: {lane.never}"
    mine = cases_of(lane, cases)
    if not mine:
        return "no test in this run"
    passed = sum(c.outcome == "passed" for c in mine)
    failed = sum(c.outcome == "failed" for c in mine)
    skipped = [c for c in mine if c.outcome == "skipped"]
    if failed:
        return f"**{failed} failed**, {passed} passed of {len(mine)}"
    if skipped and not passed:
        return f"skipped: {skipped[0].reason}"
    text = f"{passed} passed"
    return text + (f", {len(skipped)} skipped ({skipped[0].reason})" if skipped else "")


def run_stamp(path) -> str:
    """When the pytest run in a junit file started (its testsuite timestamp)."""
    suite = ET.parse(path).getroot()
    suite = suite if suite.tag == "testsuite" else suite.find("testsuite")
    return (suite.get("timestamp") or "unknown time")[:16].replace("T", " ") if suite is not None else "unknown time"


def table(cases: list[Case], stamp: str = "") -> str:
    from bench import machine

    lines = [f"From the pytest run of {stamp or machine.today()} on {machine.cpu_text()}.", "",
             "| Blender | build | GPU backend | run as | result in that run |",
             "| --- | --- | --- | --- | --- |"]
    for lane in LANES:
        lines.append(f"| {lane.blender} | {lane.build} | {lane.backend} | {lane.mode} | {cell(lane, cases)} |")
    return "\n".join(lines)


def run_tests(junit: Path) -> None:
    command = [sys.executable, "-m", "pytest", *MATRIX_TESTS, "-q", "-p", "no:cacheprovider",
               f"--junitxml={junit}"]
    done = subprocess.run(command, cwd=REPO)
    if done.returncode not in (0, 1):  # 1: some test failed, which the table shows
        raise SystemExit(f"pytest exited with {done.returncode}; no table written")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--junit", type=Path, nargs="+",
                        help="pytest --junitxml files to read instead of running (a test in a later "
                             "file, e.g. a rerun, replaces its result in an earlier one)")
    parser.add_argument("--write", type=Path, help=f"rewrite the '{BLOCK}' block of this page")
    args = parser.parse_args(argv)
    if args.junit is not None:
        latest = {}
        for path in args.junit:
            latest.update({(case.file, case.name): case for case in read_junit(path)})
        cases = list(latest.values())
        stamp = run_stamp(args.junit[-1])
    else:
        with tempfile.TemporaryDirectory() as folder:
            junit = Path(folder) / "junit.xml"
            run_tests(junit)
            cases = read_junit(junit)
            stamp = run_stamp(junit)
    body = table(cases, stamp)
    if args.write is not None:
        docblock.replace_block(args.write, BLOCK, body)
    print(body)
    return 0 if not any(c.outcome == "failed" for lane in LANES for c in cases_of(lane, cases)) else 1


if __name__ == "__main__":
    sys.exit(main())
