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

import fuzz_cases
from slim_addon.cli.main import main
from slim_addon.core.io import load_model, save_model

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


def test_demo_writes_image_and_report(capsys, tmp_path):
    pytest.importorskip("slim_addon.core.raycast")
    image = pytest.importorskip("slim_addon.core.image")
    code, out, err = run_cli(capsys, "demo", tmp_path / "demo", "--size", 64, 48)
    assert code == 0, err
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert report["ok"] is True
    assert [s["name"] for s in report["steps"]][:3] == ["load", "validate", "render_cpu"]
    render = next(s for s in report["steps"] if s["name"] == "render_cpu")
    png = image.read_png(render["image"])
    assert png.shape[:2] == (48, 64)
    assert render["hit_pixels"] > 200 and png[..., -1].astype(bool).sum() == render["hit_pixels"]
    assert "render_cpu" in out and "total" in out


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
