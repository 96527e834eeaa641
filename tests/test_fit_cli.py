"""`python -m slim_addon fit`: outputs, REPORT.json, exit codes, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from slim_addon.cli.main import main
from slim_addon.core.formats.model_io import load_model

REPO = Path(__file__).resolve().parents[1]
REPORT_KEYS = {"input_points", "nodes", "leaves", "max_level", "seconds", "tolerance", "diag", "rms", "p99", "max"}


def run_cli(capsys, *argv):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def test_fit_writes_a_model_and_a_complete_report(capsys, tmp_path, torus_xyz):
    out, report = tmp_path / "t.slim", tmp_path / "r.json"
    code, stdout, stderr = run_cli(capsys, "fit", torus_xyz, "-o", out, "--report", report, "--views", "3")
    assert code == 0, stderr
    model = load_model(out)
    facts = json.loads(report.read_text())
    assert REPORT_KEYS <= set(facts)
    assert facts["nodes"] == model.node_count and facts["leaves"] == int(model.is_leaf.sum())
    assert facts["input_points"] == 3000 and facts["unmatched"] == 0
    assert facts["tolerance"] == pytest.approx(1e-3 * facts["diag"])
    assert facts["p99"] <= facts["tolerance"] and facts["max"] <= 3 * facts["tolerance"]
    assert facts["invented"]["views"] == 3 and facts["invented"]["pixels"] > 1000
    assert model.metadata["fit"]["tolerance"] == facts["tolerance"]
    assert "wrote" in stdout and "rendered surface vs scan" in stdout
    assert "%" in stderr  # the progress bar
    assert facts["worst"]["distance"] == pytest.approx(facts["max"]) and len(facts["worst"]["position"]) == 3
    assert facts["worst_leaf"]["error"] > 0 and facts["outliers"]["points"] == 0


def test_absolute_and_relative_tolerances_and_max_degree(capsys, tmp_path, torus_xyz):
    out = tmp_path / "a.slim"
    code, _, err = run_cli(capsys, "fit", torus_xyz, "-o", out, "--tolerance", "0.02", "--max-degree", "1", "-q")
    assert code == 0 and err == ""
    model = load_model(out)
    assert model.metadata["fit"]["tolerance"] == 0.02 and set(np.unique(model.degrees)) == {1}
    code, _, _ = run_cli(capsys, "fit", torus_xyz, "-o", out, "--tolerance", "0.005", "--relative", "-q")
    assert code == 0
    assert load_model(out).metadata["fit"]["tolerance"] == pytest.approx(0.005 * load_model(out).metadata["fit"]["diag"])


@pytest.mark.parametrize("argv,code,message", [
    (["--max-degree", "4"], 2, "invalid choice"),
    (["--tolerance", "-1"], 2, "finite number > 0"),
    (["--relative"], 1, "--relative needs --tolerance"),
    (["--tolerance", "0.9", "--relative"], 1, "relative tolerance"),
    (["--views", "15"], 2, "0..14"),
])
def test_bad_options(capsys, tmp_path, torus_xyz, argv, code, message):
    got, _, err = run_cli(capsys, "fit", torus_xyz, "-o", tmp_path / "x.slim", *argv)
    assert got == code and message in err
    assert not (tmp_path / "x.slim").exists()


def test_bad_scans_are_one_line_errors(capsys, tmp_path):
    garbage = tmp_path / "junk.ply"
    garbage.write_bytes(bytes(range(256)) * 8)
    code, _, err = run_cli(capsys, "fit", garbage, "-o", tmp_path / "x.slim", "-q")
    assert code == 1 and err.count("\n") == 1 and err.startswith("error:") and "not a PLY" in err
    line = tmp_path / "line.xyz"
    np.savetxt(line, np.outer(np.linspace(0, 1, 50), [1.0, 2.0, 3.0]))
    code, _, err = run_cli(capsys, "fit", line, "-o", tmp_path / "x.slim", "-q")
    assert code == 1 and "collinear" in err and err.count("\n") == 1
    code, _, err = run_cli(capsys, "fit", tmp_path / "missing.ply", "-o", tmp_path / "x.slim", "-q")
    assert code == 1 and "cannot read" in err
    code, _, err = run_cli(capsys, "fit", line, "-o", tmp_path / "x.obj")
    assert code == 2 and ".slim" in err
    assert not (tmp_path / "x.slim").exists()


def test_module_entry_point_runs(tmp_path, torus_xyz):
    out = tmp_path / "m.slim"
    proc = subprocess.run([sys.executable, "-m", "slim_addon", "fit", str(torus_xyz), "-o", str(out),
                           "--tolerance", "0.01", "--relative"],
                          cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert out.exists() and load_model(out).node_count > 0


def test_tiled_fit_on_workers_equals_the_serial_one(capsys, tmp_path, torus_xyz):
    one, two, report = tmp_path / "one.slim", tmp_path / "two.slim", tmp_path / "r.json"
    code, _, err = run_cli(capsys, "fit", torus_xyz, "-o", one, "--tile-points", "1000", "--workers", "1", "-q")
    assert code == 0, err
    code, _, err = run_cli(capsys, "fit", torus_xyz, "-o", two, "--tile-points", "1000", "--workers", "2",
                           "--report", report, "-q")
    assert code == 0, err
    a, b = load_model(one), load_model(two)
    for key in ("centers", "radii", "degrees", "coeffs", "parents", "errors"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    facts = json.loads(report.read_text())
    assert facts["tiles"]["count"] > 2 and facts["tiles"]["workers"] == 2 and facts["tiles"]["runner"] == "processes"
    assert facts["unmatched"] == 0 and facts["p99"] <= facts["tolerance"]


@pytest.mark.parametrize("argv, message", [(("--workers", "0"), "1 or more workers"),
                                           (("--workers", "two"), "whole number"),
                                           (("--tile-points", "10"), "at least 1000")])
def test_bad_worker_and_tile_options_are_usage_errors(capsys, tmp_path, torus_xyz, argv, message):
    code, _, err = run_cli(capsys, "fit", torus_xyz, "-o", tmp_path / "x.slim", *argv)
    assert code == 2 and message in err and not (tmp_path / "x.slim").exists()


def test_slim2t_output_needs_quadrics_and_reduce_cubics_gives_them(capsys, tmp_path, torus_xyz):
    """A default (cubic) fit to .slim2t is refused before any work, naming
    the ways out; --reduce-cubics writes quadrics and prints the added error."""
    out = tmp_path / "t.slim2t"
    code, _, err = run_cli(capsys, "fit", torus_xyz, "-o", out)
    assert code == 1 and "--reduce-cubics" in err and "--max-degree 2" in err and not out.exists()
    code, stdout, err = run_cli(capsys, "fit", torus_xyz, "-o", out, "--reduce-cubics", "--quiet")
    assert code == 0, err
    assert (load_model(out).degrees <= 2).all() and "tolerances" in stdout
