"""core/scan_io.py: every supported format, cleaning, and clean errors on
bad files."""

from __future__ import annotations

import numpy as np
import pytest

from slim_addon.core.errors import SlimInputError
from slim_addon.core.formats.scan_io import load_scan, scan_from_arrays

trimesh = pytest.importorskip("trimesh")


@pytest.fixture
def mesh():
    return trimesh.creation.icosphere(subdivisions=2, radius=2.0)


@pytest.mark.parametrize("ext", [".ply", ".obj", ".stl", ".off", ".glb"])
def test_meshes_load_with_outward_normals(tmp_path, mesh, ext):
    path = tmp_path / f"ball{ext}"
    mesh.export(path)
    scan = load_scan(path)
    assert scan.is_mesh and len(scan.points) == len(mesh.vertices)  # STL duplicates are merged back
    radial = scan.points / np.linalg.norm(scan.points, axis=1, keepdims=True)
    assert np.min(np.einsum("ij,ij->i", scan.normals, radial)) > 0.98
    np.testing.assert_allclose(np.linalg.norm(scan.points, axis=1), 2.0, rtol=1e-6)


def test_inside_out_closed_mesh_gets_outward_normals(tmp_path, mesh):
    flipped = trimesh.Trimesh(mesh.vertices, mesh.faces[:, ::-1], process=False)
    path = tmp_path / "inverted.ply"
    flipped.export(path)
    scan = load_scan(path)
    assert np.min(np.einsum("ij,ij->i", scan.normals, scan.points)) > 0


def test_ply_point_cloud_with_and_without_normals(tmp_path):
    rng = np.random.default_rng(0)
    p = rng.normal(size=(100, 3))
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    header = "ply\nformat binary_little_endian 1.0\nelement vertex 100\n" + "".join(
        f"property float {c}\n" for c in "x y z nx ny nz".split()) + "end_header\n"
    path = tmp_path / "cloud.ply"
    path.write_bytes(header.encode() + np.c_[p, n].astype("<f4").tobytes())
    scan = load_scan(path)
    assert not scan.is_mesh and scan.normals is not None
    np.testing.assert_allclose(scan.normals, n, atol=1e-6)
    bare = tmp_path / "bare.ply"
    trimesh.PointCloud(p).export(bare)
    scan = load_scan(bare)
    assert scan.normals is None and len(scan.points) == 100


def test_text_point_files(tmp_path):
    rng = np.random.default_rng(1)
    p = rng.normal(size=(50, 3))
    n = p / np.linalg.norm(p, axis=1, keepdims=True)
    xyz = tmp_path / "a.xyz"
    xyz.write_text("# comment\n" + "\n".join(" ".join(f"{v:.9g}" for v in row) for row in np.c_[p, n]))
    scan = load_scan(xyz)
    np.testing.assert_allclose(scan.points, p, rtol=1e-8)
    np.testing.assert_allclose(scan.normals, n, atol=1e-8)
    # PTS: a count line, then x y z intensity r g b (no normals).
    pts = tmp_path / "b.pts"
    rows = np.c_[p, np.full(50, 7.0), np.full((50, 3), 200.0)]
    pts.write_text("50\n" + "\n".join(" ".join(f"{v:.9g}" for v in row) for row in rows))
    scan = load_scan(pts)
    assert scan.normals is None
    np.testing.assert_allclose(scan.points, p, rtol=1e-8)
    # Six columns that are colours, not unit normals, are ignored.
    rgb = tmp_path / "c.xyz"
    rgb.write_text("\n".join(" ".join(f"{v:.9g}" for v in row) for row in np.c_[p, np.full((50, 3), 128.0)]))
    assert load_scan(rgb).normals is None


def test_cleaning_drops_nan_and_duplicates_and_remaps_faces():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [np.nan, 0, 0], [1, 0, 0], [0, 0, 1]], float)
    f = np.array([[0, 1, 2], [0, 4, 5], [3, 1, 2], [1, 4, 2]])
    scan = scan_from_arrays(p, faces=f)
    assert scan.dropped == {"non_finite": 1, "duplicates": 1, "degenerate_faces": 1}
    assert len(scan.points) == 4
    # Faces still name the same positions.
    np.testing.assert_array_equal(scan.points[scan.faces], [p[[0, 1, 2]], p[[0, 1, 5]]])


def test_bad_normals_are_forgotten():
    p = np.random.default_rng(2).random((10, 3))
    n = np.ones((10, 3))
    n[3] = 0.0
    scan = scan_from_arrays(p, n)
    assert scan.normals is None and scan.dropped["bad_normals"] == 1


@pytest.mark.parametrize("name,content,message", [
    ("empty.ply", b"", "empty"),
    ("garbage.ply", bytes(range(256)) * 4, "not a PLY"),
    ("garbage.obj", b"\x00\xff" * 300, "no geometry|no points|cannot parse"),
    ("garbage.stl", b"solid x\nfacet nonsense\n" * 10, "no geometry|no points|cannot parse"),
    ("noend.ply", b"ply\nformat ascii 1.0\nelement vertex 3\n", "end_header"),
    ("huge.ply", b"ply\nformat binary_little_endian 1.0\nelement vertex 1000000000000\n"
                 b"property float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 24, "promises more"),
    ("words.xyz", b"1 2 3\n4 five 6\n", "not a number"),
    ("ragged.xyz", b"1 2 3\n4 5\n", "columns"),
    ("two.xyz", b"1 2\n3 4\n", "x y z"),
    ("binary.xyz", b"\x00\x01\x02" * 100, "binary"),
    ("comments.xyz", b"# nothing here\n\n", "no points"),
])
def test_bad_files_raise_clear_errors(tmp_path, name, content, message):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(SlimInputError, match=message):
        load_scan(path)


def test_missing_unsupported_and_directory(tmp_path):
    with pytest.raises(SlimInputError, match="cannot read"):
        load_scan(tmp_path / "nope.ply")
    with pytest.raises(SlimInputError, match="unsupported scan extension"):
        load_scan(tmp_path / "scan.fbx")
    folder = tmp_path / "dir.ply"
    folder.mkdir()
    with pytest.raises(SlimInputError, match="directory"):
        load_scan(folder)


def test_array_shapes_are_checked():
    with pytest.raises(SlimInputError, match="no usable points"):
        scan_from_arrays(np.zeros((0, 3)))
    with pytest.raises(SlimInputError, match=r"\(N, 3\)"):
        scan_from_arrays(np.zeros((4, 2)))
    with pytest.raises(SlimInputError, match="normals have shape"):
        scan_from_arrays(np.zeros((4, 3)), np.zeros((3, 3)))
    with pytest.raises(SlimInputError, match="outside"):
        scan_from_arrays(np.random.default_rng(0).random((4, 3)), faces=[[0, 1, 9]])
    with pytest.raises(SlimInputError, match="no usable points"):
        scan_from_arrays(np.full((5, 3), np.nan))


# ------------------------------------------------------- big files (issue 17)
def _cloud(n, offset=0.0, seed=0):
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3))
    nrm = p / np.linalg.norm(p, axis=1, keepdims=True)
    return nrm * 3.0 + offset, nrm


@pytest.mark.parametrize("with_normals", [True, False])
@pytest.mark.parametrize("dtype, encoding", [("<f4", "binary_little_endian"), (">f8", "binary_big_endian")])
def test_big_binary_ply_is_streamed_like_trimesh_reads_it(tmp_path, monkeypatch, with_normals, dtype, encoding):
    from slim_addon.core.formats import scan_stream

    p, n = _cloud(5000)
    names = ["x", "y", "z"] + (["nx", "ny", "nz"] if with_normals else []) + ["intensity"]
    kind = "float" if dtype[1:] == "f4" else "double"
    rec = np.zeros(len(p), dtype=[(k, dtype) for k in names[:-1]] + [("intensity", "u1")])
    for k, axis in enumerate("xyz"):
        rec[axis] = p[:, k]
        if with_normals:
            rec["n" + axis] = n[:, k]
    rec["intensity"] = 7
    header = "ply\nformat %s 1.0\ncomment a cloud\nelement vertex %d\n%s" % (encoding, len(p), "".join(
        f"property {kind} {k}\n" for k in names[:-1])) + "property uchar intensity\nelement face 0\n" \
        "property list uchar int vertex_indices\nend_header\n"
    path = tmp_path / "cloud.ply"
    path.write_bytes(header.encode() + rec.tobytes())
    plain = load_scan(path)  # small: trimesh
    layout = scan_stream.binary_ply_layout(path)
    assert layout is not None and layout.count == len(p) and layout.normals == with_normals
    monkeypatch.setattr(scan_stream, "STREAM_BYTES", 0)
    monkeypatch.setattr(scan_stream, "CHUNK_POINTS", 777)
    streamed = load_scan(path)
    assert np.array_equal(streamed.points, plain.points)
    assert (streamed.normals is None) == (not with_normals) == (plain.normals is None)
    if with_normals:
        assert np.array_equal(streamed.normals, plain.normals)
    # A header promising more vertices than the file holds is a clear error.
    path.write_bytes(header.replace(f"vertex {len(p)}", f"vertex {len(p) + 10}").encode() + rec.tobytes())
    with pytest.raises(SlimInputError, match="promises"):
        load_scan(path)


def test_a_ply_mesh_is_not_streamed(tmp_path):
    from slim_addon.core.formats import scan_stream

    path = tmp_path / "ball.ply"
    trimesh.creation.icosphere(subdivisions=1).export(path)  # binary, with faces
    assert scan_stream.binary_ply_layout(path) is None


def test_big_text_files_are_read_in_blocks_like_small_ones(tmp_path, monkeypatch):
    from slim_addon.core.formats import scan_stream

    p, n = _cloud(3000, offset=1.0e6)
    body = "\n".join(" ".join(f"{v:.17g}" for v in row) for row in np.c_[p, n])
    path = tmp_path / "cloud.pts"
    half = body.index("\n", len(body) // 2)
    path.write_text(f"# a comment\n{len(p)}\n// another\n{body[:half]}\n\n  \n{body[half + 1:]}\n")  # blank lines
    plain = load_scan(path)
    monkeypatch.setattr(scan_stream, "STREAM_BYTES", 0)
    monkeypatch.setattr(scan_stream, "TEXT_BLOCK_BYTES", 4096)  # many blocks, cut mid-line
    streamed = load_scan(path)
    assert np.array_equal(streamed.points, plain.points) and np.array_equal(streamed.normals, plain.normals)
    assert np.array_equal(streamed.points, p)  # float64 kept 1e6 from the origin
    path.write_text(body + "\n1 2 x 0 0 1\n")
    with pytest.raises(SlimInputError, match="not a number"):
        load_scan(path)
    path.write_text(body + "\n1 2 3 4\n5 6\n")  # as many numbers as two good lines, but not in rows
    with pytest.raises(SlimInputError, match=f"line {len(p) + 1} has 4 columns"):
        load_scan(path)


@pytest.mark.parametrize("ext", [".las", ".laz"])
def test_las_and_laz_keep_georeferenced_precision(tmp_path, ext):
    laspy = pytest.importorskip("laspy")
    if ext == ".laz" and not laspy.LazBackend.detect_available():
        pytest.skip("no LAZ backend (lazrs)")
    p, _ = _cloud(4000, offset=np.array([4.5e5, 5.2e6, 120.0]))
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.offsets = np.floor(p.min(axis=0))
    header.scales = np.array([1e-4, 1e-4, 1e-4])
    las = laspy.LasData(header)
    las.x, las.y, las.z = p[:, 0], p[:, 1], p[:, 2]
    path = tmp_path / f"tile{ext}"
    las.write(str(path))
    scan = load_scan(path)
    assert scan.normals is None and len(scan.points) == len(p)
    # Each point within the file's own quantum (float32 would be off by metres).
    from slim_addon.core.fit.spatial import PointIndex

    d, _ = PointIndex(scan.points).knn(p, 1)
    assert np.max(d[:, 0]) <= 0.5e-4 * np.sqrt(3) * 1.001
    assert scan.colors is None  # point format 3 with every colour zero: none
    # Colours: 8-bit values in the 16-bit fields (common) and true 16-bit ones.
    for top in (255, 65535):
        las.red = np.where(p[:, 0] < np.median(p[:, 0]), top, 0)
        las.green = np.zeros(len(p), dtype=np.uint16)
        las.blue = np.where(p[:, 0] < np.median(p[:, 0]), 0, top)
        las.write(str(path))
        scan = load_scan(path)
        left = scan.points[:, 0] < np.median(p[:, 0])
        assert np.allclose(scan.colors[left], [1.0, 0.0, 0.0]) and np.allclose(scan.colors[~left], [0.0, 0.0, 1.0])
    path.write_bytes(b"LASF" + b"\x00" * 50)
    with pytest.raises(SlimInputError, match="LAS"):
        load_scan(path)
