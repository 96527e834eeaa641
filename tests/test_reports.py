"""Reports that regenerate and checks that can fail (issue 13): the
generated blocks of docs/STABILITY.md agree with themselves and with the
cases, a GPU that draws nothing fails every gpu case, an open finding that
is fixed fails until it is unmarked, and `demo` fails (exit 1, a clear
message) when a GPU or Cycles step fails where bpy is installed."""

from __future__ import annotations

import json
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

from slim_addon.cli import cmd_demo
from slim_addon.cli.main import main
from slim_verify import docblock, fuzz, stability

REPO = Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "STABILITY.md"


def block_problems(block: str) -> list[str]:
    """What is wrong with a stability block: a summary that disagrees with
    the rows it sums up, or text the renderer would not write from them."""
    rows, device, summary = stability.parse_block(block)
    problems = []
    statuses = [stability.row_status(row) for row in rows]
    counts = re.fullmatch(r"(\d+) of (\d+) cases passed, (\d+) failed(?:, (\d+) open)?(?:, (\d+) skipped)?",
                          summary)
    if counts is None:
        return [f"no summary line in the block (got {summary!r})"]
    passed, total, failed, opened, skipped = (int(g or 0) for g in counts.groups())
    for name, said, counted in (("cases", total, len(rows)), ("passed", passed, statuses.count("pass")),
                                ("failed", failed, statuses.count("FAIL")), ("open", opened, statuses.count("open")),
                                ("skipped", skipped, statuses.count("skipped"))):
        if said != counted:
            problems.append(f"summary says {said} {name}, the rows have {counted}")
    if stability.render_block(rows, device) != block:
        problems.append("the block is not what render_block makes of its own rows (edited by hand?)")
    return problems


@pytest.fixture(scope="module")
def committed_block() -> str:
    return docblock.read_block(PAGE, stability.BLOCK_NAME)


def test_committed_stability_summary_agrees_with_its_rows(committed_block):
    assert block_problems(committed_block) == []


def test_a_hand_edited_row_or_summary_is_caught(committed_block):
    rows, device, _ = stability.parse_block(committed_block)
    first_pass = next(i for i, row in enumerate(rows) if stability.row_status(row) == "pass")
    edited = committed_block.replace(" | " + rows[first_pass][-1] + " |", " | FAIL: edited by hand |", 1)
    assert edited != committed_block
    problems = block_problems(edited)
    assert any("failed, the rows have" in p for p in problems) and any("render_block" in p for p in problems)
    summary = stability.parse_block(committed_block)[2]
    passed = int(summary.split()[0])
    retold = committed_block.replace(summary, summary.replace(f"{passed} of", f"{passed - 1} of", 1))
    assert any(p.startswith("summary says") for p in block_problems(retold))


def test_committed_table_lists_every_case_in_order(committed_block):
    rows, _, _ = stability.parse_block(committed_block)
    assert [(row[0], row[1]) for row in rows] == [(c.name, c.stage) for c in stability.cases()], \
        "the cases changed: run `make stability`"


def test_committed_fuzz_block_is_a_whole_run_without_failures():
    block = docblock.read_block(PAGE, fuzz.BLOCK_NAME)
    command = re.match(r"`python -m slim_verify\.fuzz --cases (\d+) --seed (\d+)`:", block)
    assert command, block[:200]
    ran = re.search(r"^\s+(\d+) cases in [\d.]+ s \([\d.]+ ms each\), (\d+) failures$", block, re.M)
    assert ran and ran.group(1) == command.group(1) == "100000" and ran.group(2) == "0"
    assert fuzz.READER_BUG not in block


# ---------------------------------------------------------------- GPU cases
def _draws_nothing(model, camera, options) -> dict:
    h, w = camera.height, camera.width
    return {"mask": np.zeros((h, w), bool), "depth": np.full((h, w), np.inf, np.float32),
            "position": np.zeros((h, w, 3), np.float32), "normal": np.zeros((h, w, 3), np.float32),
            "color": np.zeros((h, w, 4), np.float32), "weight": np.zeros((h, w), np.float32)}


def test_a_gpu_that_draws_nothing_fails_every_gpu_case():
    env = stability.Env(gpu_render=_draws_nothing, gpu_device="nothing")
    results = [stability.run_case(c, env) for c in stability.cases(["gpu"])]
    assert [r.case.name for r in results if r.status != "FAIL"] == []
    weights = [r for r in results if r.case.name.startswith("weights near 0")]
    assert len(weights) == 2
    for r in weights:  # the cases the reference may rightly leave empty fail on their control scene
        assert "control_depth_ok = 0, need >= 0.995" in r.failures, r.failures


def test_the_weight_cases_pass_a_gpu_that_draws_the_reference():
    from slim_addon.core.render import raycast

    env = stability.Env(gpu_render=lambda m, cam, opt: raycast.render(m, cam, opt, dtype=np.float32))
    for case in stability.cases(["gpu"]):
        if "weight" in case.name:
            result = stability.run_case(case, env)
            assert result.passed, (case.name, result.failures)
            assert result.measurement.extra["control_covered"] > 500


# -------------------------------------------------------------- open cases
def _case(covered: int, finding: str) -> stability.StabilityCase:
    return stability.StabilityCase("toy", "cpu", "a toy case", stability.Bound(min_covered=10),
                                   lambda env, bound: stability.Measurement(covered=covered), open_finding=finding)


def test_an_open_case_is_open_while_it_misses_and_fails_once_it_meets_its_bound():
    missing = stability.run_case(_case(3, "the toy misses"))
    assert missing.status == "open" and not missing.passed
    assert stability.result_row(missing)[-1].startswith("open: the toy misses (misses: covers 3 < 10")
    fixed = stability.run_case(_case(30, "the toy misses"))
    assert fixed.status == "FAIL" and "open finding (the toy misses) is fixed" in fixed.failures[0]
    assert stability.run_case(_case(30, "")).status == "pass"
    assert stability.summary_line([missing, fixed]) == "0 of 2 cases passed, 1 failed, 1 open"


def test_write_refuses_a_partial_table(tmp_path):
    page = tmp_path / "page.md"
    page.write_text("x\n")
    assert main(["stability", "--stages", "cpu", "--write", str(page)]) == 1
    assert page.read_text() == "x\n"


# -------------------------------------------------------------------- demo
def _failed_run(argv, returncode=1, stderr="Traceback ...\nRuntimeError: no GPU context"):
    return subprocess.CompletedProcess(argv, returncode, "", stderr)


@pytest.mark.parametrize("step, what", [("render_fit_gpu", "the GPU passes"), ("render_cycles", "the Cycles render")])
def test_demo_fails_when_a_blender_step_fails_where_bpy_is_installed(monkeypatch, capsys, tmp_path, step, what):
    real = dict((s.name, s.run) for s in cmd_demo.STEPS)[step]

    def prepared(ctx):  # what the earlier steps would have left
        ctx.fitted_path = ctx.mesh_path = ctx.outdir / "fit.slim"
        ctx.camera_path = ctx.outdir / "camera.json"
        return real(ctx)

    monkeypatch.setattr(cmd_demo, "bpy_missing_reason", lambda: "")
    monkeypatch.setattr(cmd_demo, "_run_python", lambda argv: _failed_run(argv))
    monkeypatch.setattr(cmd_demo, "STEPS", [cmd_demo.Step(step, prepared)])
    assert main(["demo", str(tmp_path / "demo")]) == 1
    err = capsys.readouterr().err
    assert f"error: demo step '{step}' failed: {what}" in err and "RuntimeError: no GPU context" in err
    assert "although bpy is installed here" in err
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert report["ok"] is False and report["steps"][0]["status"] == "failed"


@pytest.mark.parametrize("step", ["render_fit_gpu", "render_cycles"])
def test_demo_skips_a_blender_step_only_without_bpy(monkeypatch, tmp_path, step):
    from slim_addon.core.formats import load_model

    real = dict((s.name, s.run) for s in cmd_demo.STEPS)[step]
    monkeypatch.setattr(cmd_demo, "bpy_missing_reason", lambda: "bpy is not installed for python")
    monkeypatch.setattr(cmd_demo, "_run_python", lambda argv: pytest.fail("ran a step that cannot run"))
    ctx = cmd_demo.DemoContext(outdir=tmp_path, model_path=cmd_demo.DEFAULT_MODEL, size=(8, 8))
    ctx.fitted = load_model(cmd_demo.DEFAULT_MODEL)
    ctx.fitted_path = ctx.mesh_path = tmp_path / "fit.slim"
    line, facts = real(ctx)
    assert line.startswith("skipped: ") and "not available here: bpy is not installed" in facts["skipped"]


def test_demo_knows_whether_bpy_is_here():
    import importlib.util

    assert (cmd_demo.bpy_missing_reason() == "") == (importlib.util.find_spec("bpy") is not None)
