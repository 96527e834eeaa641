"""core/fit/distributed.py: the tile tasks on a local Dask cluster (two
worker processes on the loopback interface) give the local fit's nodes."""

from __future__ import annotations

import numpy as np
import pytest

from slim_addon.core.errors import SlimInputError
from slim_addon.core.fit import FitOptions
from slim_addon.core.fit.tiles import fit_tiled
from slim_addon.core.formats.scan_io import scan_from_arrays

distributed = pytest.importorskip("distributed")

FIELDS = ("centers", "radii", "degrees", "coeffs", "parents", "errors")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as c:
        yield c


def test_a_cluster_fit_equals_the_local_fit(cluster):
    from slim_addon.cli.cluster import ClusterRunner
    from slim_addon.core.fit.parallel import fit_scaled

    rng = np.random.default_rng(5)
    p = rng.normal(size=(6000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    p *= (1.0, 0.7, 0.5)
    scan = scan_from_arrays(p, None)
    local = fit_tiled(scan, FitOptions(tolerance=2e-3), tile_points=1500)
    runner = ClusterRunner(cluster.scheduler_address)
    try:
        model = fit_scaled(scan, FitOptions(tolerance=2e-3), tile_points=1500, runner=runner)
    finally:
        runner.close()
    assert local.metadata["fit"]["tiles"]["count"] > 4
    assert model.metadata["fit"]["tiles"]["runner"] == "dask" and model.metadata["fit"]["tiles"]["workers"] == 2
    # The same nodes; their coefficients (local units, |grad g| ~ 1, so a
    # shift of 1e-9 x the radius at most) may differ in the last bits: Dask
    # workers run BLAS on one thread, this process on several.
    for key in ("centers", "radii", "degrees", "parents"):
        assert np.array_equal(getattr(model, key), getattr(local, key)), key
    np.testing.assert_allclose(model.coeffs, local.coeffs, rtol=0, atol=1e-9)
    np.testing.assert_allclose(model.errors, local.errors, rtol=1e-9, atol=1e-12 * model.diagonal())
    runner = ClusterRunner(cluster.scheduler_address, upload=False)
    assert runner.workers == 2
    runner.close()


def test_an_unreachable_scheduler_is_a_clear_error(monkeypatch):
    from slim_addon.cli import cluster as dist

    monkeypatch.setattr(dist, "CONNECT_TIMEOUT", 2)
    with pytest.raises(SlimInputError, match="cannot reach the Dask scheduler"):
        dist.ClusterRunner("tcp://127.0.0.1:9")


def test_the_cli_fits_on_the_cluster(cluster, tmp_path, capsys, torus_xyz):
    import json

    from slim_addon.cli.main import main
    from slim_addon.core.formats.model_io import load_model

    scan = torus_xyz
    local, remote, report = tmp_path / "local.slim", tmp_path / "remote.slim", tmp_path / "r.json"
    assert main(["fit", str(scan), "-o", str(local), "--tile-points", "1000", "--workers", "1", "-q"]) == 0
    assert main(["fit", str(scan), "-o", str(remote), "--tile-points", "1000", "--cluster", cluster.scheduler_address,
                 "--report", str(report), "-q"]) == 0
    a, b = load_model(local), load_model(remote)
    for key in ("centers", "radii", "degrees", "parents"):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    np.testing.assert_allclose(a.coeffs, b.coeffs, rtol=0, atol=1e-9)
    assert json.loads(report.read_text())["tiles"]["runner"] == "dask"
    capsys.readouterr()
