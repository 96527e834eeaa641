"""The benchmark page's plot writer (bench/svgplot.py) and the README's
explainer figure (tools/make_explainer_figure.py): valid SVG that shows
what it is given, nothing it cannot show."""

import importlib.util
import math
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SVG = "{http://www.w3.org/2000/svg}"


def _load(path: Path, name: str):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


svgplot = _load(REPO / "bench" / "svgplot.py", "svgplot")


def _texts(root) -> list[str]:
    return [t.text or "" for t in root.iter(f"{SVG}text")]


def test_log_plot_marks_every_point_inside_the_axes(tmp_path):
    series = [svgplot.Series("a", [(0.5, 2.0), (3.0, 40.0), (20.0, 700.0)], labels=["p", "q", "r"]),
              svgplot.Series("b", [(1.0, 5.0), (10.0, 50.0)], line="dashed", marker="square")]
    path = svgplot.line_plot(tmp_path / "p.svg", series, title="T", caption="dev\n2026-12-14", xlabel="x",
                             ylabel="y")
    root = ET.parse(path).getroot()
    frame = next(r for r in root.iter(f"{SVG}rect") if r.get("stroke") == "#888")
    x0, y0 = float(frame.get("x")), float(frame.get("y"))
    x1, y1 = x0 + float(frame.get("width")), y0 + float(frame.get("height"))
    dots = [(float(c.get("cx")), float(c.get("cy"))) for c in root.iter(f"{SVG}circle")]
    assert len(dots) == 3 + 1  # series a's points plus its legend marker
    for x, y in dots[:3]:
        assert x0 <= x <= x1 and y0 <= y <= y1
    # log axes: decades from 0.1 to 100 in x, 1 to 1000 in y
    texts = _texts(root)
    for tick in ("0.1", "1", "10", "100", "1000"):
        assert tick in texts
    assert {"p", "q", "r", "a", "b", "dev", "2026-12-14", "T"} <= set(texts)
    # equal ratios are equal distances on a log axis
    (xa, _), (xb, _), (xc, _) = dots[:3]
    assert math.isclose((xb - xa) / math.log10(6), (xc - xb) / math.log10(20 / 3), rel_tol=1e-3)


def test_points_a_log_axis_cannot_show_are_left_out(tmp_path):
    s = svgplot.Series("a", [(1.0, 0.0), (2.0, float("nan")), (3.0, 4.0), (-1.0, 5.0), (5.0, 6.0)])
    root = ET.parse(svgplot.line_plot(tmp_path / "p.svg", [s], title="T", caption="c", xlabel="x",
                                      ylabel="y")).getroot()
    assert len(list(root.iter(f"{SVG}circle"))) == 2 + 1


def test_linear_axes_start_at_zero_and_cover_the_data(tmp_path):
    s = svgplot.Series("a", [(10.0, 3.0), (250.0, 97.0)])
    root = ET.parse(svgplot.line_plot(tmp_path / "p.svg", [s], title="T", caption="c", xlabel="x", ylabel="y",
                                      logx=False, logy=False)).getroot()
    ticks = [float(t) for t in _texts(root) if t.replace(".", "", 1).isdigit()]
    assert min(ticks) == 0 and max(ticks) >= 250


def test_nothing_to_plot_is_an_error_and_writes_no_file(tmp_path):
    with pytest.raises(ValueError, match="nothing to plot"):
        svgplot.line_plot(tmp_path / "p.svg", [svgplot.Series("a", [(0.0, -1.0)])], title="T", caption="c",
                          xlabel="x", ylabel="y")
    assert not list(tmp_path.iterdir())


def test_explainer_figure_draws_every_node_and_a_blended_hit(tmp_path):
    figure = _load(REPO / "tools" / "make_explainer_figure.py", "make_explainer_figure")
    path = tmp_path / "slim.svg"
    assert figure.main(["x", str(path)]) == 0
    root = ET.parse(path).getroot()
    supports = [c for c in root.iter(f"{SVG}circle") if c.get("stroke") == "#bbb"]
    assert len(supports) == 2 * figure.NODES + 1  # the picture, its inset and the legend
    assert any(c.get("fill") == "#ffcc00" for c in root.iter(f"{SVG}circle"))
    # The blended curve closes: marching squares gives at least one segment per grid cell it crosses.
    assert len([line for line in root.iter(f"{SVG}line") if line.get("stroke") == "black"]) > 200
