"""tools/version_matrix.py: the README's table of tested versions is built
from a pytest run's junit XML, each test counted in the lane its
parametrize id names, failures and skip reasons shown."""

import importlib.util
import sys

import pytest

from slim_verify.blender_runner import REPO

JUNIT = """<?xml version="1.0" encoding="utf-8"?>
<testsuites><testsuite name="pytest">
<testcase classname="tests.test_versions" name="test_runs[blender52-vulkan]"/>
<testcase classname="tests.test_versions" name="test_depth[blender52-vulkan]"><failure message="x"/></testcase>
<testcase classname="tests.test_versions" name="test_runs[blender52-opengl]"/>
<testcase classname="tests.test_blender_gui" name="test_occlude[blender52-vulkan-PERSP]"/>
<testcase classname="tests.test_blender_gui" name="test_occlude[blender43-opengl-ORTHO]"/>
<testcase classname="tests.test_blender_to_mesh" name="test_report[blender43]"/>
<testcase classname="tests.test_blender_runner" name="test_gui_smoke_in_blender_binary_under_xvfb[blender52]"/>
<testcase classname="tests.test_blender_runner" name="test_gpu_smoke_in_bpy[bpy45]">
<skipped message="Skipped: .venv45 not built (run `make venv45`)"/></testcase>
<testcase classname="tests.test_blender_runner" name="test_gpu_smoke_in_bpy[bpy50]"/>
<testcase classname="tests.test_api" name="test_plain"/>
</testsuite></testsuites>
"""


@pytest.fixture(scope="module")
def matrix():
    spec = importlib.util.spec_from_file_location("version_matrix", REPO / "tools" / "version_matrix.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules["version_matrix"] = module  # dataclasses look their module up there
    try:
        spec.loader.exec_module(module)
    finally:
        del sys.modules["version_matrix"]
    return module


@pytest.fixture
def rows(matrix, tmp_path):
    path = tmp_path / "junit.xml"
    path.write_text(JUNIT, encoding="utf-8")
    cases = matrix.read_junit(path)
    return {(lane.blender, lane.backend, lane.mode): matrix.cell(lane, cases) for lane in matrix.LANES}


def test_each_test_counts_in_the_lane_its_id_names(rows):
    assert rows[("5.2 LTS", "Vulkan (lavapipe)", "-b")] == "**1 failed**, 1 passed of 2"
    assert rows[("5.2 LTS", "Vulkan (lavapipe)", "GUI")] == "1 passed"
    assert rows[("5.2 LTS", "OpenGL", "-b")] == "1 passed"  # not the Vulkan ones
    assert rows[("5.2 LTS", "OpenGL", "GUI")] == "1 passed"  # the smoke test under Xvfb
    assert rows[("4.3", "OpenGL", "-b")] == "1 passed"  # a bare blender43 id is OpenGL
    assert rows[("4.3", "OpenGL", "GUI")] == "1 passed"
    assert rows[("5.0.1", "OpenGL", "module")] == "1 passed"


def test_skips_and_missing_lanes_say_why(rows):
    assert rows[("4.5 LTS", "OpenGL", "module")] == "skipped: .venv45 not built (run `make venv45`)"
    assert rows[("4.2 LTS", "OpenGL", "module")] == "no test in this run"
    assert rows[("4.5 LTS", "Vulkan", "module")].startswith("not run: bpy modules take no command line")
    assert rows[("any", "Metal", "-")].startswith("not run: needs a Mac")


def test_the_table_goes_into_its_block(matrix, tmp_path):
    junit = tmp_path / "junit.xml"
    junit.write_text(JUNIT, encoding="utf-8")
    page = tmp_path / "README.md"
    page.write_text(f"intro\n{matrix.docblock.begin_marker(matrix.BLOCK)}\nold\n<!-- END generated -->\nend\n",
                    encoding="utf-8")
    assert matrix.main(["--junit", str(junit), "--write", str(page)]) == 1  # a lane's test failed
    text = page.read_text(encoding="utf-8")
    assert "old" not in text and text.startswith("intro\n") and text.endswith("end\n")
    assert "| 5.2 LTS | Debian sid binary | Vulkan (lavapipe) | -b | **1 failed**, 1 passed of 2 |" in text


def test_a_rerun_replaces_the_earlier_result(matrix, tmp_path, capsys):
    first, rerun = tmp_path / "first.xml", tmp_path / "rerun.xml"
    first.write_text(JUNIT, encoding="utf-8")
    rerun.write_text('<testsuites><testsuite><testcase classname="tests.test_versions" '
                     'name="test_depth[blender52-vulkan]"/></testsuite></testsuites>', encoding="utf-8")
    assert matrix.main(["--junit", str(first), str(rerun)]) == 0
    assert "| 5.2 LTS | Debian sid binary | Vulkan (lavapipe) | -b | 2 passed |" in capsys.readouterr().out
