"""The field's file formats: the LAS 1.4 Classification Lookup VLR and the described extra bytes
of the labelled output, E57 input (pye57) and the optional COPC output (copclib)."""
from __future__ import annotations

import laspy
import numpy as np
import pytest

import struct

EXPECTED_NAMES = {64: "lining", 65: "ancillary", 2: "pavement track", 7: "noise"}


def _lookup_from_bytes(path) -> dict[int, str]:
    """The Classification Lookup VLR parsed from the file's own bytes, by the LAS 1.4 layout
    (no laspy): header size at 94, VLR count at 100; each VLR a 54-byte header (reserved u16,
    user id char[16], record id u16, length u16, description char[32]) then its data."""
    raw = open(path, "rb").read(1 << 20)
    assert raw[:4] == b"LASF"
    header_size, = struct.unpack_from("<H", raw, 94)
    n_vlrs, = struct.unpack_from("<I", raw, 100)
    at, found = header_size, []
    for _ in range(n_vlrs):
        user, record, length = struct.unpack_from("<2x16sHH", raw, at)
        if user.rstrip(b"\0") == b"LASF_Spec" and record == 0:
            found.append(raw[at + 54:at + 54 + length])
        at += 54 + length
    assert len(found) == 1
    data = found[0]
    assert len(data) == 256 * 16
    out = {}
    for code, text in struct.iter_unpack("<B15s", data):
        if text.rstrip(b"\0"):
            out[code] = text.rstrip(b"\0").decode("ascii")
    return out


@pytest.mark.parametrize("stream", ["no", "yes"])
def test_labelled_las_names_its_classes_and_describes_noise_prob(tube_cloud, tmp_path, stream):
    from tunnelclean_schemas.denoise import DenoiseParams
    from tunnelclean.denoise import denoise
    from tunnelclean.io import write
    from tunnelclean.io.las import read_class_lookup

    inp = tmp_path / "tube.laz"
    write(inp, tube_cloud)
    s = denoise(DenoiseParams(input=inp, out=tmp_path / "out", method="sor", stream=stream,
                              chunk_size=10_000))
    for kind in ("labelled", "clean", "noise"):
        path = tmp_path / "out" / s["outputs"][kind]
        assert _lookup_from_bytes(path) == EXPECTED_NAMES
        las = laspy.read(path)
        assert read_class_lookup(las.header) == EXPECTED_NAMES
        eb = {d.name: d for d in las.point_format.extra_dimensions}
        assert eb["noise_prob"].description.startswith("P(removed")
    labelled = laspy.read(tmp_path / "out" / s["outputs"]["labelled"])
    assert set(np.unique(labelled.classification)) <= set(EXPECTED_NAMES)


def test_lookup_replaces_an_inputs_own_and_rejects_long_names(tube_cloud, tmp_path):
    from tunnelclean.io import read, write
    from tunnelclean.io.las import class_lookup_vlr

    first = write(tmp_path / "a.las", tube_cloud, classification=np.full(len(tube_cloud), 64))
    again = write(tmp_path / "b.las", read(first), classification=np.full(len(tube_cloud), 7))
    assert _lookup_from_bytes(again) == EXPECTED_NAMES     # one VLR, not two
    with pytest.raises(ValueError, match="15"):
        class_lookup_vlr({64: "a lining longer than fifteen"})


def _quat(axis, angle):
    """(w, x, y, z) of a rotation of ``angle`` radians about ``axis``."""
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis]


def _write_two_scans(path, tube_cloud):
    """Two scans of the tube in their scanners' own frames, each with its pose: the file's
    frame holds the tube at its world position."""
    from scipy.spatial.transform import Rotation

    pye57 = pytest.importorskip("pye57", reason="pye57 (the [e57] extra) is not installed")
    world = tube_cloud.world
    half = len(world) // 2
    poses = [(_quat([0, 0, 1], 0.7), np.array([512003.0, 5402001.0, 201.0])),
             (_quat([1, 1, 0], -0.4), np.array([512006.0, 5401999.5, 199.0]))]
    e57 = pye57.E57(str(path), mode="w")
    truth = []
    for k, (q, t) in enumerate(poses):
        pts = world[:half] if k == 0 else world[half:]
        rot = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy: x, y, z, w
        local = (pts - t) @ rot                       # inverse pose: R^T (p - t)
        inten = np.linspace(0, 1, len(pts))
        e57.write_scan_raw({"cartesianX": local[:, 0], "cartesianY": local[:, 1],
                            "cartesianZ": local[:, 2], "intensity": inten,
                            "colorRed": np.full(len(pts), 200, np.uint8),
                            "colorGreen": np.full(len(pts), 100, np.uint8),
                            "colorBlue": np.full(len(pts), 50, np.uint8)},
                           name=f"station {k}", rotation=q, translation=t)
        truth.append(pts)
    e57.close()
    return truth


def test_e57_scans_land_in_one_frame_with_their_ids(tube_cloud, tmp_path):
    from tunnelclean.io import read

    path = tmp_path / "two.e57"
    truth = _write_two_scans(path, tube_cloud)
    c = read(path)
    assert len(c) == sum(map(len, truth))
    ids = np.asarray(c.attributes["point_source_id"])
    for k, pts in enumerate(truth):
        got = c.world[ids == k]
        assert len(got) == len(pts)
        assert np.abs(got - pts).max() < 1e-6          # each pose applied (metres)
    assert np.asarray(c.attributes["red"]).max() == 200 * 257
    c32 = read(path, dtype=np.float32)
    assert np.abs(c32.world - c.world).max() < 1e-3 and np.any(c32.origin)


def test_e57_denoise_writes_laz_keeping_scan_ids(tube_cloud, tmp_path):
    from tunnelclean_schemas.denoise import DenoiseParams
    from tunnelclean.denoise import denoise

    path = tmp_path / "two.e57"
    _write_two_scans(path, tube_cloud)
    s = denoise(DenoiseParams(input=path, out=tmp_path / "out", method="sor"))
    assert s["outputs"]["labelled"] == "two.labelled.laz"
    las = laspy.read(tmp_path / "out" / "two.labelled.laz")
    assert las.header.point_count == len(tube_cloud)
    assert sorted(np.unique(las.point_source_id)) == [0, 1]
    assert _lookup_from_bytes(tmp_path / "out" / "two.labelled.laz") == EXPECTED_NAMES


def test_e57_without_pye57_names_the_file_and_the_install(tmp_path, monkeypatch):
    import sys

    from tunnelclean.errors import UnsupportedFormatError
    from tunnelclean.io import read

    path = tmp_path / "scan.e57"
    path.write_bytes(b"ASTM-E57" + bytes(100))
    monkeypatch.setitem(sys.modules, "pye57", None)
    with pytest.raises(UnsupportedFormatError) as err:
        read(path)
    assert str(path) in str(err.value) and "pip install" in str(err.value)
    assert "[e57]" in str(err.value)


def _sorted_records(x, y, z, cls):
    a = np.c_[np.asarray(x), np.asarray(y), np.asarray(z), np.asarray(cls)].astype(np.int64)
    return a[np.lexsort(a.T[::-1])]


def test_denoise_copc_output_reads_back_with_laspys_copc_reader(tube_cloud, tmp_path):
    pytest.importorskip("copclib", reason="copclib (the [copc] extra) is not installed")
    import json

    from typer.testing import CliRunner

    from tunnelclean_cli import app
    from tunnelclean.io import write

    inp = write(tmp_path / "tube.laz", tube_cloud)
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["denoise", str(inp), "--out", str(out), "--method", "sor",
                                 "--copc"])
    assert r.exit_code == 0, r.output
    copc = out / "tube.labelled.copc.laz"
    assert str(copc) in r.output
    assert json.loads((out / "summary.json").read_text())["outputs"]["copc"] == copc.name
    labelled = laspy.read(out / "tube.labelled.laz")
    with laspy.CopcReader.open(copc) as reader:            # laspy's reader, not copclib's
        pts = reader.query()
        assert reader.header.point_count == len(pts) == len(labelled.points)
        box = laspy.copc.Bounds(mins=np.array([512002.0, 5401990.0, 190.0]),
                                maxs=np.array([512003.5, 5402010.0, 210.0]))
        part = reader.query(bounds=box)
    # the same records (raw integer coordinates and codes), in octree order
    assert np.array_equal(_sorted_records(pts.X, pts.Y, pts.Z, pts.classification),
                          _sorted_records(labelled.X, labelled.Y, labelled.Z,
                                          labelled.classification))
    inside = (labelled.x >= 512002.0) & (labelled.x <= 512003.5)
    assert len(part) == int(inside.sum()) > 0               # the octree's bounds are right
    # a deep octree (many nodes, several levels) reads back the same way
    from tunnelclean.io.copc import write_copc

    deep = write_copc(tmp_path / "deep.copc.laz", labelled, grid=16, max_node_points=1_000)
    with laspy.CopcReader.open(deep) as reader:
        assert len(list(reader.root_page.entries.values())) > 8
        pts = reader.query()
        part = reader.query(bounds=box)
        coarse = reader.query(level=0)
    assert np.array_equal(_sorted_records(pts.X, pts.Y, pts.Z, pts.classification),
                          _sorted_records(labelled.X, labelled.Y, labelled.Z,
                                          labelled.classification))
    assert len(part) == int(inside.sum()) and 0 < len(coarse) <= 16 ** 3


def test_octree_keys_bound_their_nodes():
    from tunnelclean.io.copc import octree_keys

    rng = np.random.default_rng(0)
    xyz = rng.uniform(0, 10, (50_000, 3))
    keys = octree_keys(xyz, center=np.full(3, 5.0), halfsize=5.0, grid=8, max_node_points=2_000)
    assert keys[:, 0].max() >= 2
    nodes, counts = np.unique(keys, axis=0, return_counts=True)
    for (d, *ijk), c in zip(nodes, counts):
        size = 10.0 / 2 ** d
        sel = np.all(keys == [d, *ijk], axis=1)
        assert np.all(xyz[sel] >= np.array(ijk) * size - 1e-9)
        assert np.all(xyz[sel] <= (np.array(ijk) + 1) * size + 1e-9)
        assert c <= max(2_000, 8 ** 3)


def test_copc_without_copclib_names_the_install(tube_cloud, tmp_path, monkeypatch):
    import sys

    from tunnelclean.errors import UnsupportedFormatError
    from tunnelclean.io import write
    from tunnelclean.io.copc import write_copc

    inp = write(tmp_path / "t.las", tube_cloud)
    monkeypatch.setitem(sys.modules, "copclib", None)
    with pytest.raises(UnsupportedFormatError, match=r"pip install 'tunnelclean\[copc\]'"):
        write_copc(tmp_path / "t.copc.laz", laspy.read(inp))


def test_copc_keeps_the_crs_wkt(tmp_path):
    pytest.importorskip("copclib", reason="copclib (the [copc] extra) is not installed")
    from laspy.vlrs.known import WktCoordinateSystemVlr

    from tunnelclean.io.copc import write_copc

    h = laspy.LasHeader(point_format=6, version="1.4")
    h.scales, h.offsets = [0.001] * 3, [512000.0, 5402000.0, 0.0]
    wkt = 'PROJCS["ETRS89 / UTM zone 32N",GEOGCS["ETRS89"]]'
    h.vlrs.append(WktCoordinateSystemVlr(wkt))
    las = laspy.LasData(h)
    las.x, las.y, las.z = 512000 + np.arange(100.0) / 10, np.full(100, 5402000.0), np.zeros(100)
    back = laspy.read(write_copc(tmp_path / "w.copc.laz", las))
    found = [v.string for v in [*back.header.vlrs, *(back.header.evlrs or [])]
             if v.record_id == 2112]
    assert [s.rstrip("\0") for s in found] == [wkt]


@pytest.mark.parametrize("fmt, extra", [(6, None), (7, None), (8, "int16"), (10, "float64"),
                                        (7, "noise_prob")])
def test_output_records_equal_laspys_own_conversion(tmp_path, fmt, extra):
    """The writer builds each output record as the input's bytes plus noise_prob (one raw copy);
    it must give exactly the records laspy's field-by-field add_extra_dim gives, whatever the
    point format and the extra bytes the input already has (noise_prob included: a re-run)."""
    from tunnelclean.denoise.outputs import _LasStreams, _rows

    rng = np.random.default_rng(3)
    n = 5000
    header = laspy.LasHeader(point_format=fmt, version="1.4")
    header.scales = [0.001] * 3
    if extra:
        header.add_extra_dims([laspy.ExtraBytesParams(
            name=extra, type=np.float32 if extra == "noise_prob" else np.dtype(extra))])
    dtype = header.point_format.dtype()
    raw = rng.integers(0, 256, n * dtype.itemsize, dtype=np.uint8).view(dtype)
    rec = laspy.ScaleAwarePointRecord(raw, header.point_format, header.scales, header.offsets)
    codes = rng.choice([64, 65, 2, 7], n).astype(np.uint8)
    prob = rng.random(n).astype(np.float32)
    streams = _LasStreams(tmp_path, {}, header)
    fast_header, fast = streams._convert(rec, codes, prob)
    ref_header, ref = streams._convert_legacy(rec, codes, prob)
    assert fast.array.dtype == ref.array.dtype
    assert fast.array.tobytes() == ref.array.tobytes()
    assert list(fast_header.point_format.dimension_names) == list(ref_header.point_format.dimension_names)
    sel = np.flatnonzero(codes == 7)
    assert _rows(fast, sel).array.tobytes() == ref.array[sel].tobytes()
