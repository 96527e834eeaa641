"""Hostile input (issue 8): a few thousand mutation cases of slim_verify/fuzz.py
over valid .slim / .slim2t files and the scan readers' formats. Only the
clean errors may come out (SlimFormatError for models, SlimInputError for
scans), a file that still decodes renders without NaN, no case allocates
more than 64 MB plus 64 x its size, none runs past the time limit. The
harness itself is checked too: a hang, a leak and a wrong error are caught."""

import time

import numpy as np
import pytest

from slim_verify import fuzz


@pytest.fixture(scope="module")
def report():
    # Every case for errors and hangs, every 4th under tracemalloc (which
    # makes a case six times slower): 1,000 memory checks. `make fuzz`
    # traces all of its 100,000.
    return fuzz.run(4000, seed=2026, time_limit=20.0, trace_every=4)


def test_only_clean_errors_bounded_memory_no_hang(report):
    assert report.cases == 4000 and report.traced_cases == 1000
    assert report.ok, fuzz.summary(report)


def test_the_cases_reach_both_the_errors_and_the_renderer(report):
    seen = {kind: {o for (k, o), n in report.outcomes.items() if k == kind} for kind in fuzz.KINDS}
    assert {"SlimFormatError", "rendered"} <= seen["slim"]
    assert {"SlimFormatError", "rendered"} <= seen["slim2t"]
    assert {"SlimInputError", "read"} <= seen["scan"]
    # Half the .slim mutations get fresh checksums: most errors come from the parser.
    assert report.outcomes[("slim", "SlimFormatError")] > 500


def test_plan_is_deterministic_and_covers_every_seed():
    a, b = fuzz.plan(600, seed=5), fuzz.plan(600, seed=5)
    assert [x[1] for x in a] == [x[1] for x in b]
    names = {seed.name for seed, _ in a}
    assert names == {s.name for s in fuzz.model_seeds() + fuzz.scan_seeds()}


def test_harness_catches_a_hang_a_leak_and_a_wrong_error(monkeypatch):
    def hostile(seed, data, index, folder):
        if index == 0:
            time.sleep(5)  # past the limit
        elif index == 1:
            np.ones(40 * 2 ** 20 // 8).sum()  # 40 MB for a file of a few KB
            return "read"
        elif index == 2:
            raise ValueError("bare numpy error")
        return "read"

    monkeypatch.setattr(fuzz, "_run_one", hostile)
    report = fuzz.run(4, kinds=("slim",), time_limit=0.3, memory_mb=16.0)
    what = {index: text for _, _, index, text in report.failures}
    assert "still running" in what[0]
    assert "allocated" in what[1] and "MB" in what[1]
    assert what[2] == "ValueError: bare numpy error"
    assert 3 not in what


def test_every_kth_case_is_traced(monkeypatch):
    def leaky(seed, data, index, folder):
        np.ones(40 * 2 ** 20 // 8).sum()  # 40 MB for a file of a few KB, every case
        return "read"

    monkeypatch.setattr(fuzz, "_run_one", leaky)
    report = fuzz.run(7, kinds=("slim",), memory_mb=16.0, trace_every=3)
    assert report.traced_cases == 3 and sorted(index for *_, index, _ in report.failures) == [0, 3, 6]
    with pytest.raises(ValueError):
        fuzz.run(1, trace_every=0)


def test_a_bare_error_inside_a_reader_is_a_reader_bug_and_fails_the_run(monkeypatch):
    # The net in errors.decode_guarded no longer passes a reader's slip off
    # as a clean rejection: it is counted apart and fails the run.
    from slim_addon.core.formats import slim as format_slim

    def slipping(header, payload, n, name):
        raise IndexError("index 7 is out of bounds")

    monkeypatch.setattr(format_slim, "_read_arrays", slipping)
    report = fuzz.run(40, kinds=("slim",), trace_memory=False)
    bugs = report.outcomes[("slim", fuzz.READER_BUG)]
    assert bugs > 0 and not report.ok
    assert len(report.failures) == bugs
    assert all(what.startswith("SlimReaderBug: ") and "IndexError" in what for _, _, _, what in report.failures)
    assert "reader bug" in fuzz.summary(report)
