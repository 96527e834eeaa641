"""The native .slim format: round trips, layout, versioning, atomic writes,
and every kind of malformed file giving SlimFormatError."""

from __future__ import annotations

import json
import os
import stat
import struct
import tracemalloc
import zlib

import numpy as np
import pytest

from slim_verify import fuzz_cases
from slim_addon.core.formats import slim as format_slim
from slim_addon.core.errors import SlimFormatError, SlimInputError
from slim_addon.core.formats.model_io import (
    atomic_write_bytes,
    load_model,
    model_from_bytes,
    model_to_bytes,
    save_model,
)
from slim_addon.core.model import SlimModel


def assert_same_model(a: SlimModel, b: SlimModel) -> None:
    for name in ("centers", "radii", "degrees", "coeffs", "parents", "errors"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape, name
        np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.oriented == b.oriented


def test_round_trip_is_exact_for_every_degree(tmp_path):
    model = fuzz_cases.small_model(40)
    model.metadata.update({"units": "mm", "source": {"scan": "bunny.ply"}, "fit": {"tolerance": 1e-3},
                           "numpy scalar": np.float64(2.5), "unicode": "Zürich ✓"})
    path = tmp_path / "m.slim"
    save_model(model, path)
    back = load_model(path)
    assert_same_model(model, back)
    assert set(np.unique(back.degrees)) == {1, 2, 3}
    assert back.metadata == {"units": "mm", "source": {"scan": "bunny.ply"}, "fit": {"tolerance": 1e-3},
                             "numpy scalar": 2.5, "unicode": "Zürich ✓", "note": "fuzz seed"}


def test_unoriented_and_empty_models_round_trip():
    model = fuzz_cases.small_model(5)
    model.oriented = False
    assert model_from_bytes(model_to_bytes(model, ".slim"), ".slim").oriented is False
    empty = SlimModel(np.zeros((0, 3)), [], [], np.zeros((0, 20)))
    back = model_from_bytes(model_to_bytes(empty, ".slim"), ".slim")
    assert back.node_count == 0 and back.coeffs.shape == (0, 20)
    assert back.metadata == {"units": "unknown"}


def test_encoding_is_deterministic_and_matches_the_documented_layout():
    model = fuzz_cases.small_model(9)
    data = format_slim.encode(model)
    assert data == format_slim.encode(model.copy())
    magic, major, hlen, hcrc, pcrc = struct.unpack_from("<8sIIII", data, 0)
    assert (magic, major) == (b"SLIMSURF", 1)
    header_bytes = data[24:24 + hlen]
    assert zlib.crc32(header_bytes) == hcrc
    header = json.loads(header_bytes)
    start = (24 + hlen + 7) // 8 * 8
    assert set(data[24 + hlen:start]) <= {0}
    payload = data[start:]
    assert zlib.crc32(payload) == pcrc and header["payload_bytes"] == len(payload)
    assert header["format"] == "slim" and header["format_version"] == [1, 0]
    assert header["node_count"] == 9 and header["oriented"] is True and header["units"] == "mm"
    assert header["error_stats"]["max"] == pytest.approx(model.errors[model.is_leaf].max())
    for entry in header["arrays"]:
        assert entry["offset"] % 8 == 0
        arr = np.frombuffer(payload, dtype=entry["dtype"], count=int(np.prod(entry["shape"])),
                            offset=entry["offset"]).reshape(entry["shape"])
        np.testing.assert_array_equal(arr, getattr(model, entry["name"]))


def test_newer_minor_version_extras_are_ignored():
    model = fuzz_cases.small_model(6)
    header, payload = fuzz_cases.split_slim(format_slim.encode(model))
    header["format_version"] = [1, 7]
    header["future_key"] = {"anything": [1, 2]}
    extra = np.arange(6, dtype="<f8")
    header["arrays"].append({"name": "curvature", "dtype": "<f8", "shape": [6], "offset": len(payload),
                             "nbytes": 48})
    header["payload_bytes"] = len(payload) + 48
    back = format_slim.decode(format_slim.pack(header, payload + extra.tobytes()))
    assert_same_model(model, back)


def test_newer_major_version_is_refused_with_a_clear_message():
    header, payload = fuzz_cases.split_slim(format_slim.encode(fuzz_cases.small_model()))
    with pytest.raises(SlimFormatError, match=r"unsupported format version 3.*reads version 1"):
        format_slim.decode(format_slim.pack(header, payload, major=3), "future.slim")


@pytest.mark.parametrize("case", fuzz_cases.slim_cases(), ids=lambda c: c.name)
def test_malformed_file_gives_a_clear_format_error(case, tmp_path):
    path = tmp_path / "bad.slim"
    path.write_bytes(case.data)
    with pytest.raises(SlimFormatError) as info:
        load_model(path)
    message = str(info.value)
    assert case.expect in message.lower(), message
    assert message.startswith(str(path)), message


def test_at_least_twelve_kinds_of_malformed_file():
    kinds = {c.expect for c in fuzz_cases.slim_cases()}
    assert len(kinds) >= 12


def test_absurd_node_count_fails_fast_without_allocating():
    header, payload = fuzz_cases.split_slim(format_slim.encode(fuzz_cases.small_model()))
    for n, size in ((10 ** 12, header["payload_bytes"]), (10 ** 12, 10 ** 14), (2 ** 62, 2 ** 70)):
        header.update(node_count=n, payload_bytes=size)
        for entry in header["arrays"]:
            entry["shape"][0] = n
        data = format_slim.pack(header, payload)
        tracemalloc.start()
        with pytest.raises(SlimFormatError, match="absurd node count|truncated arrays"):
            format_slim.decode(data)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert peak < 1 << 20, peak


def test_random_mutations_only_ever_give_format_errors():
    rng = np.random.default_rng(1)
    good = format_slim.encode(fuzz_cases.small_model())
    cases = fuzz_cases.header_text_mutations(good)
    for _ in range(600):
        data = good
        for _ in range(int(rng.integers(1, 4))):
            data = fuzz_cases.mutate(data, rng, ".slim")
        cases.append(data)
    for data in cases:
        try:
            model = format_slim.decode(data)
        except SlimFormatError:
            continue
        model.validate()  # anything accepted is a valid model


def test_load_model_reports_missing_files_directories_and_unknown_extensions(tmp_path):
    with pytest.raises(SlimFormatError, match="cannot read"):
        load_model(tmp_path / "absent.slim")
    (tmp_path / "dir.slim").mkdir()
    with pytest.raises(SlimFormatError, match="is a directory"):
        load_model(tmp_path / "dir.slim")
    (tmp_path / "mesh.obj").write_text("v 0 0 0\n")
    with pytest.raises(SlimFormatError, match="unsupported model extension '.obj'"):
        load_model(tmp_path / "mesh.obj")
    with pytest.raises(SlimInputError, match="unsupported"):
        save_model(fuzz_cases.small_model(), tmp_path / "out.ply")


def test_extension_is_case_insensitive(tmp_path):
    save_model(fuzz_cases.small_model(), tmp_path / "UPPER.SLIM")
    assert load_model(tmp_path / "UPPER.SLIM").node_count == 7


def test_failed_save_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "keep.slim"
    save_model(fuzz_cases.small_model(), path)
    before = path.read_bytes()
    broken = fuzz_cases.small_model()
    broken.radii[2] = -1.0
    with pytest.raises(SlimFormatError, match="node 2"):
        save_model(broken, path)
    unjsonable = fuzz_cases.small_model()
    unjsonable.metadata["bad"] = object()
    with pytest.raises(SlimFormatError, match="metadata cannot be written as JSON"):
        save_model(unjsonable, path)
    assert path.read_bytes() == before
    assert sorted(os.listdir(tmp_path)) == ["keep.slim"]


def test_atomic_write_replaces_whole_files_with_normal_permissions(tmp_path):
    path = tmp_path / "f.bin"
    atomic_write_bytes(path, b"first")
    mode = stat.S_IMODE(path.stat().st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
    os.chmod(path, 0o640)
    atomic_write_bytes(path, b"second")
    assert path.read_bytes() == b"second" and stat.S_IMODE(path.stat().st_mode) == 0o640
    with pytest.raises(SlimInputError, match="does not exist"):
        atomic_write_bytes(tmp_path / "no" / "such" / "f.bin", b"x")
    assert sorted(os.listdir(tmp_path)) == ["f.bin"]


def test_interrupted_atomic_write_removes_its_temporary(tmp_path):
    path = tmp_path / "f.bin"
    atomic_write_bytes(path, b"old")
    with pytest.raises(TypeError):
        atomic_write_bytes(path, "not bytes")  # fails half-way, after the temp file exists
    assert path.read_bytes() == b"old" and sorted(os.listdir(tmp_path)) == ["f.bin"]


def test_unknown_format_keys_are_input_errors():
    with pytest.raises(SlimInputError, match="unknown model format '.obj'"):
        model_from_bytes(b"", ".obj")
    with pytest.raises(SlimInputError, match="unknown model format"):
        model_to_bytes(fuzz_cases.small_model(), "slim")


def test_a_bare_error_escaping_the_reader_is_reported_as_a_reader_bug(monkeypatch):
    # Still a SlimFormatError for the user (one clean message naming the
    # file), but not a clean rejection: the fuzzer tells the two apart.
    from slim_addon.core.errors import SlimReaderBug

    def slipping(header, payload, n, name):
        raise ValueError("cannot reshape array")

    data = format_slim.encode(fuzz_cases.small_model())
    monkeypatch.setattr(format_slim, "_read_arrays", slipping)
    with pytest.raises(SlimReaderBug, match=r"^bug\.slim: the \.slim reader failed .*ValueError: cannot reshape"):
        format_slim.decode(data, "bug.slim")
    monkeypatch.undo()
    with pytest.raises(SlimFormatError) as clean:
        format_slim.decode(data[:40], "cut.slim")
    assert not isinstance(clean.value, SlimReaderBug)
