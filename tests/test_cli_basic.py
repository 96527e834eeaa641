"""The simple CLI subcommands: info, validate, convert, demo; exit codes and
one-line errors."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from slim_verify import fuzz_cases
from slim_addon.cli.main import main
from slim_addon.core.formats.model_io import load_model, save_model

REPO = Path(__file__).resolve().parents[1]
TORUS = REPO / "sample_models" / "torus.slim"
PLANES = REPO / "sample_models" / "planes.slim"


def run_cli(capsys, *argv):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_info_text_names_the_counts(capsys):
    code, out, err = run_cli(capsys, "info", TORUS)
    assert code == 0 and err == ""
    assert "nodes      1017   leaves 800   roots 16   levels 3" in out
    assert "per level  16, 201, 800" in out
    assert "degrees    1: 0   2: 1017   3: 0" in out
    assert "oriented   yes" in out and '"units": "m"' in out


def test_info_json_is_complete_and_correct(capsys):
    code, out, _ = run_cli(capsys, "info", PLANES, "--json")
    facts = json.loads(out)
    model = load_model(PLANES)
    assert code == 0
    assert facts["format"] == "slim" and facts["nodes"] == model.node_count == 255
    assert facts["leaves"] == 192 and facts["roots"] == 3 and facts["levels"] == 4
    assert facts["nodes_per_level"] == [3, 12, 48, 192]
    assert facts["degrees"] == {"1": 255, "2": 0, "3": 0}
    lo, hi = model.bounds()
    assert facts["bounds"] == {"min": lo.tolist(), "max": hi.tolist()}
    assert facts["oriented"] is True and facts["metadata"]["source"]["shape"] == "plane_patches"
    assert facts["leaf_errors"]["max"] == pytest.approx(model.errors[model.is_leaf].max())


def test_validate_exit_codes_and_reasons(capsys, tmp_path):
    code, out, err = run_cli(capsys, "validate", TORUS)
    assert code == 0 and out.startswith("valid:") and err == ""
    bad = tmp_path / "bad.slim"
    data = bytearray(TORUS.read_bytes())
    data[-100] ^= 0xFF
    bad.write_bytes(bytes(data))
    code, out, err = run_cli(capsys, "validate", bad)
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and "payload checksum mismatch" in err
    for case in fuzz_cases.slim2t_cases()[:6]:
        path = tmp_path / "case.slim2t"
        path.write_bytes(case.data)
        code, _, err = run_cli(capsys, "validate", path)
        assert code == 1 and case.expect in err.lower() and err.count("\n") == 1


def test_convert_both_ways(capsys, tmp_path):
    code, out, _ = run_cli(capsys, "convert", TORUS, tmp_path / "t.slim2t")
    assert code == 0 and "1017 nodes" in out and "dropped metadata" in out
    code, _, _ = run_cli(capsys, "convert", tmp_path / "t.slim2t", tmp_path / "t.slim")
    assert code == 0
    back, orig = load_model(tmp_path / "t.slim"), load_model(TORUS)
    np.testing.assert_array_equal(back.parents, orig.parents)
    np.testing.assert_allclose(back.centers, orig.centers, atol=1e-6)
    assert (tmp_path / "t.slim2t").read_bytes() == (REPO / "sample_models" / "torus.slim2t").read_bytes()


def test_convert_errors_are_one_line_and_write_nothing(capsys, tmp_path):
    code, _, err = run_cli(capsys, "convert", TORUS, tmp_path / "t.txt")
    assert code == 1 and "unsupported model extension '.txt'" in err and err.count("\n") == 1
    code, _, err = run_cli(capsys, "convert", tmp_path / "absent.slim", tmp_path / "x.slim2t")
    assert code == 1 and "cannot read" in err
    save_model(fuzz_cases.small_model(), tmp_path / "cubic.slim")
    code, _, err = run_cli(capsys, "convert", tmp_path / "cubic.slim", tmp_path / "cubic.slim2t")
    assert code == 1 and "cubic" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cubic.slim"]


@pytest.mark.parametrize("argv", [[], ["nonsense"], ["info"], ["convert", "a.slim"], ["demo", "--size", "a", "b"],
                                  ["info", "x.slim", "--bogus"]])
def test_bad_usage_exits_2(capsys, argv):
    code, out, err = run_cli(capsys, *argv)
    assert code == 2 and "error:" in err and "Traceback" not in err


DEMO_STEPS = ["load", "validate", "render_cpu", "fit", "validate_fit", "render_fit_cpu", "render_fit_gpu",
              "polygonize", "render_cycles"]


def test_demo_writes_images_mesh_and_report(capsys, tmp_path):
    """The whole demo on the (faster to fit) synthetic torus scan; with bpy
    in this interpreter the GPU and Cycles steps run too."""
    from slim_verify import blender_runner
    import trimesh

    from slim_addon.core.formats import image
    scan = REPO / "sample_models" / "torus_scan.ply"
    code, out, err = run_cli(capsys, "demo", tmp_path / "demo", "--size", 64, 48, "--scan", scan)
    assert code == 0, err
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert report["ok"] is True
    assert [s["name"] for s in report["steps"]] == DEMO_STEPS
    steps = {s["name"]: s for s in report["steps"]}
    assert all(s["seconds"] >= 0 for s in report["steps"])
    render = steps["render_cpu"]
    png = image.read_png(render["image"])
    assert png.shape[:2] == (48, 64)
    assert render["hit_pixels"] > 200 and png[..., -1].astype(bool).sum() == render["hit_pixels"]
    for name in DEMO_STEPS:
        assert name in out
    assert "total" in out

    fitted = load_model(report["files"]["fitted_model"]).validate()
    assert fitted.node_count == steps["fit"]["nodes"] > 100
    assert image.read_png(report["files"]["fitted_cpu_image"]).shape[:2] == (48, 64)
    mesh = trimesh.load(report["files"]["mesh"], process=False)
    assert len(mesh.faces) == steps["polygonize"]["faces"] > 1000
    assert steps["polygonize"]["nonmanifold_edges"] == 0

    bpy_here = blender_runner.venv_missing_reason(Path(sys.prefix)) is None
    for name, key in (("render_fit_gpu", "fitted_gpu_image"), ("render_cycles", "cycles_image")):
        if not bpy_here:
            assert steps[name]["status"] == "skipped" and "not available here" in steps[name]["skipped"]
            continue
        assert steps[name]["status"] == "ok", steps[name]
        assert image.read_png(report["files"][key]).shape[:2] == (48, 64)
        assert steps[name]["mask_iou_vs_cpu"] > 0.9
    if bpy_here:
        assert steps["render_cycles"]["faces"] == steps["polygonize"]["faces"]


def test_demo_skips_blender_steps_only_without_bpy(capsys, tmp_path, monkeypatch):
    from slim_addon.cli import cmd_demo
    from slim_addon.core.errors import SlimError

    ctx = cmd_demo.DemoContext(outdir=tmp_path, model_path=TORUS, size=(8, 8), fitted_path=tmp_path / "x.slim",
                               camera_path=tmp_path / "camera.json", mesh_path=tmp_path / "x.ply")
    steps = (cmd_demo.step_render_fit_gpu, cmd_demo.step_render_cycles)
    # No bpy for this interpreter: the Blender steps are skipped, saying why.
    monkeypatch.setattr(cmd_demo, "bpy_missing_reason", lambda: "bpy is not installed for python-x")
    for step in steps:
        line, facts = step(ctx)
        assert line.startswith("skipped:") and "not available here: bpy is not installed" in facts["skipped"]
    # bpy is there but the step's process fails: that is a failure, not a skip.
    failed = subprocess.CompletedProcess([], 1, "", "Traceback ...\nRuntimeError: no GPU context\n")
    monkeypatch.setattr(cmd_demo, "bpy_missing_reason", lambda: "")
    monkeypatch.setattr(cmd_demo, "_run_python", lambda argv: failed)
    for step in steps:
        with pytest.raises(SlimError, match="although bpy is installed here: RuntimeError: no GPU context"):
            step(ctx)
    # The run loop marks such a step skipped and carries on.
    skipping = cmd_demo.Step("render_fit_gpu", lambda ctx: ("skipped: no GPU", {"skipped": "no GPU"}))
    monkeypatch.setattr(cmd_demo, "STEPS", [cmd_demo.STEPS[0], skipping, cmd_demo.STEPS[2]])
    code, out, err = run_cli(capsys, "demo", tmp_path / "demo", "--size", 16, 16)
    assert code == 0, err
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert report["ok"] is True
    assert [s["status"] for s in report["steps"]] == ["ok", "skipped", "ok"]
    assert "skipped: no GPU" in out


def test_demo_with_a_bad_model_fails_cleanly(capsys, tmp_path):
    bad = tmp_path / "bad.slim"
    bad.write_bytes(b"SLIMSURF" + b"\0" * 10)
    code, out, err = run_cli(capsys, "demo", tmp_path / "demo", "--model", bad)
    assert code == 1 and "demo step 'load' failed" in err and err.count("\n") == 1
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert report["ok"] is False and report["steps"][-1]["status"] == "failed"
    assert "truncated header" in report["steps"][-1]["error"]
    code, _, err = run_cli(capsys, "demo", tmp_path / "demo", "--size", 0, 10)
    assert code == 1 and "--size" in err


def test_python_dash_m_end_to_end_has_no_tracebacks(tmp_path):
    shutil.copy(TORUS, tmp_path / "t.slim")
    (tmp_path / "junk.slim2t").write_bytes(b"\x02\0\0\0\xff\xff\xff\x7f\x01\0\0\0")

    def cli(*argv):
        return subprocess.run([sys.executable, "-m", "slim_addon", *map(str, argv)], cwd=REPO,
                              capture_output=True, text=True, timeout=120)

    ok = cli("validate", tmp_path / "t.slim")
    assert ok.returncode == 0 and ok.stderr == ""
    bad = cli("info", tmp_path / "junk.slim2t")
    assert bad.returncode == 1 and "count/size mismatch" in bad.stderr
    usage = cli("validate")
    assert usage.returncode == 2
    for done in (bad, usage):
        assert "Traceback" not in done.stderr and done.stderr.count("\n") <= 2
