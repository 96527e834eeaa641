"""core/fit/parallel.py: tiles on worker processes give the serial tiled
result exactly; cancelling ends the workers; bad worker counts are errors."""

from __future__ import annotations

import time

import numpy as np
import pytest

from slim_addon.core.errors import SlimCancelled, SlimInputError
from slim_addon.core.fit import FitOptions
from slim_addon.core.fit.parallel import _PoolRunner, default_workers, fit_scaled, make_runner
from slim_addon.core.fit.tiles import SerialRunner, fit_tiled
from slim_addon.core.formats.scan_io import scan_from_arrays

FIELDS = ("centers", "radii", "degrees", "coeffs", "parents", "errors")


def torus(n, seed=0):
    rng = np.random.default_rng(seed)
    t, f = rng.random(n) * 2 * np.pi, rng.random(n) * 2 * np.pi
    normal = np.c_[np.cos(t) * np.cos(f), np.sin(t) * np.cos(f), np.sin(f)]
    return np.c_[np.cos(t), np.sin(t), np.zeros(n)] + 0.35 * normal, normal


@pytest.fixture(scope="module")
def scan():
    p, n = torus(6000)
    return scan_from_arrays(p, None)  # no normals: the normals pass runs on the workers too


@pytest.fixture(scope="module")
def serial(scan):
    return fit_tiled(scan, FitOptions(tolerance=2e-3), tile_points=1500)


def same_nodes(model, serial) -> None:
    """The same nodes: identical centres, radii, degrees and parents; the
    coefficients and fit errors may differ in their last bits, since a worker process's BLAS may split the
    batched least squares over another number of threads (seen once in a
    fresh-clone run: last-bit differences only)."""
    for key in FIELDS:
        got, want = getattr(model, key), getattr(serial, key)
        if key in ("coeffs", "errors"):
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * max(1.0, float(np.abs(want).max())))
        else:
            assert np.array_equal(got, want), key

def test_workers_give_the_serial_nodes_exactly(scan, serial):
    runner = make_runner(2)
    assert isinstance(runner, _PoolRunner) and runner.kind == "processes" and runner.reason is None
    try:
        model = fit_tiled(scan, FitOptions(tolerance=2e-3), tile_points=1500, runner=runner)
    finally:
        runner.close()
    assert serial.metadata["fit"]["tiles"]["count"] > 4
    same_nodes(model, serial)
    assert model.metadata["fit"]["tiles"]["workers"] == 2


def test_threads_give_the_same_nodes(scan, serial):
    runner = make_runner(2, prefer="threads")
    assert runner.kind == "threads" and runner.reason
    try:
        model = fit_tiled(scan, FitOptions(tolerance=2e-3), tile_points=1500, runner=runner)
    finally:
        runner.close()
    same_nodes(model, serial)


@pytest.mark.parametrize("prefer", ["processes", "threads"])
def test_cancel_stops_the_workers(scan, prefer):
    runner = make_runner(2, prefer=prefer)
    seen = []

    def progress(fraction, message):
        seen.append(message)
        return "fitted" not in message  # cancel when the first tile is in

    t0 = time.perf_counter()
    with pytest.raises(SlimCancelled):
        fit_tiled(scan, FitOptions(tolerance=2e-3), progress, tile_points=1500, runner=runner)
    assert runner.executor is None  # shut down, its processes ended
    assert any("tile 1/" in m for m in seen) and not any("merging" in m for m in seen)
    assert time.perf_counter() - t0 < 600


def test_worker_processes_need_an_importable_package(monkeypatch):
    from slim_addon.core.fit import parallel

    assert parallel.process_pool_reason() is None
    monkeypatch.setattr(parallel, "__name__", "bl_ext.user_default.slim_addon.core.fit.parallel")
    reason = parallel.process_pool_reason()
    assert reason and "bl_ext.user_default.slim_addon" in reason
    runner = parallel.make_runner(2)
    assert runner.kind == "threads" and runner.reason == reason
    runner.close()


def test_small_scans_and_bad_worker_counts(scan):
    p, n = torus(1200)
    model = fit_scaled(scan_from_arrays(p, n), FitOptions(tolerance=2e-3), workers=2, tile_points=1500)
    assert "tiles" not in model.metadata["fit"]  # one ordinary fit, no pool started
    assert isinstance(make_runner(1), SerialRunner) and default_workers() >= 1
    for bad in (0, -1, 1.5, True):
        with pytest.raises(SlimInputError, match="workers"):
            make_runner(bad)
    with pytest.raises(SlimInputError, match="tile points"):
        fit_scaled(scan, workers=1, tile_points=10)
