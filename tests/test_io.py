"""Point-cloud I/O: bit-exact LAS round trips, every format, chunked reads, clear errors."""
from __future__ import annotations

import numpy as np
import pytest

import tunnelclean.io as tio
from tunnelclean.errors import (ColumnCountError, CorruptFileError, EmptyCloudError,
                                InvalidCoordinatesError, MissingFileError, TunnelcleanError,
                                UnsupportedFormatError)

laspy = pytest.importorskip("laspy")


def random_las(point_format: int, n: int, rng, with_crs: bool = True):
    """A LAS whose every record byte is random (all fields, extra dims), with a CRS VLR."""
    header = laspy.LasHeader(point_format=point_format, version="1.4")
    header.scales = np.array([0.001, 0.001, 0.0005])
    header.offsets = np.array([512000.0, 5402000.0, 200.0])
    header.add_extra_dim(laspy.ExtraBytesParams(name="ring", type=np.uint16))
    header.add_extra_dim(laspy.ExtraBytesParams(name="quality", type=np.float32))
    if with_crs:
        header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(
            'PROJCS["ETRS89 / UTM zone 33N",GEOGCS["ETRS89"],UNIT["metre",1]]'))
    las = laspy.LasData(header=header)
    dtype = las.points.array.dtype
    raw = rng.integers(0, 256, size=n * dtype.itemsize, dtype=np.uint8).tobytes()
    las.points = laspy.PackedPointRecord(np.frombuffer(raw, dtype=dtype).copy(), header.point_format)
    las.X = rng.integers(-10_000_000, 10_000_000, n)
    las.Y = rng.integers(-10_000_000, 10_000_000, n)
    las.Z = rng.integers(-100_000, 100_000, n)
    return las


@pytest.mark.parametrize("fmt", list(range(11)))
@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_las_round_trip_is_bit_exact(tmp_path, rng, fmt, suffix):
    src = tmp_path / f"in{suffix}"
    las = random_las(fmt, 500, rng)
    if suffix == ".laz" and fmt in (9, 10):
        # lazrs 0.8 loses wave-packet fields when the scanner channel changes from point to
        # point (LAZ layered contexts); real single-channel waveform data round-trips exactly
        las.scanner_channel = np.zeros(len(las.points), np.uint8)
    las.write(src)
    cloud = tio.read(src)
    out = tio.write(tmp_path / f"out{suffix}", cloud)
    a, b = laspy.read(src), laspy.read(out)
    assert a.points.array.tobytes() == b.points.array.tobytes()
    assert b.header.point_format.id == fmt
    assert np.array_equal(a.header.scales, b.header.scales)
    assert np.array_equal(a.header.offsets, b.header.offsets)
    wkt = [v.string for v in b.header.vlrs if isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr)]
    assert wkt == [v.string for v in a.header.vlrs
                   if isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr)] and wkt
    assert {"ring", "quality"} <= set(cloud.attributes)


def test_las_classification_above_31_upgrades_legacy_format(tmp_path, rng):
    src = tmp_path / "legacy.las"
    las = random_las(3, 200, rng)
    las.write(src)
    cloud = tio.read(src)
    codes = np.where(np.arange(200) % 2 == 0, 64, 7).astype(np.uint8)
    tio.write(tmp_path / "out.laz", cloud, classification=codes)
    back = laspy.read(tmp_path / "out.laz")
    assert back.header.point_format.id == 7   # format 3 fields fit in 7
    assert np.array_equal(np.asarray(back.classification), codes)
    for dim in ("X", "Y", "Z", "intensity", "gps_time", "red", "green", "blue", "ring"):
        assert np.asarray(back[dim]).tobytes() == np.asarray(las[dim]).tobytes(), dim


@pytest.mark.parametrize("fmt", range(6))
@pytest.mark.parametrize("route", ["write", "streamed"])
def test_legacy_formats_keep_every_dimension_on_upgrade(tmp_path, rng, fmt, route):
    """Class codes above 31 need formats 6..10: every field of formats 0..5 carries over, the
    scan angle converted from whole degrees to 0.006-degree steps."""
    from tunnelclean.denoise.outputs import OutputSet
    from tunnelclean.io.las import LEGACY_TO_MODERN_FORMAT, SCAN_ANGLE_UNIT

    src = tmp_path / "legacy.las"
    las = random_las(fmt, 300, rng)
    las.write(src)
    las = laspy.read(src)
    assert np.count_nonzero(las.scan_angle_rank) > 250
    codes = np.where(np.arange(300) % 3 == 0, 64, 7).astype(np.uint8)
    if route == "write":
        out = tio.write(tmp_path / "out.laz", tio.read(src), classification=codes)
    else:
        outs = OutputSet(tmp_path, src, tio.read_las(src).las.header)
        start = 0
        for ch in tio.iter_chunks(src, chunk_size=128):
            sl = slice(start, start + len(ch))
            outs.write_chunk(ch, codes[sl], codes[sl] == 64, np.zeros(len(ch), np.float32))
            start += len(ch)
        outs.close()
        out = tmp_path / outs.names["labelled"]
    back = laspy.read(out)
    assert back.header.point_format.id == LEGACY_TO_MODERN_FORMAT[fmt]
    assert np.array_equal(np.asarray(back.classification), codes)
    for dim in las.point_format.dimension_names:
        if dim == "classification":
            continue
        if dim == "scan_angle_rank":
            deg = np.asarray(back.scan_angle, dtype=np.float64) * SCAN_ANGLE_UNIT
            assert np.array_equal(np.round(deg), np.asarray(las.scan_angle_rank)), dim
            assert np.abs(deg - np.asarray(las.scan_angle_rank)).max() <= SCAN_ANGLE_UNIT / 2
        else:
            assert np.asarray(back[dim]).tobytes() == np.asarray(las[dim]).tobytes(), dim


def test_float32_local_origin_keeps_submillimetre_on_utm(tmp_path, rng):
    las = random_las(6, 2000, rng)
    las.header.scales = np.array([0.0001] * 3)
    src = tmp_path / "utm.laz"
    las.write(src)
    c64 = tio.read(src)
    c32 = tio.read(src, dtype=np.float32)
    assert c32.xyz.dtype == np.float32 and c64.xyz.dtype == np.float64
    # the local origin is the header's bounding-box minimum in whole metres, near the cloud
    assert np.array_equal(c32.origin, np.floor(laspy.read(src).header.mins))
    assert np.all(c32.origin[:2] > 1e5) and np.array_equal(c64.origin, np.zeros(3))
    assert np.abs(c32.world - c64.xyz).max() < 1e-4
    # the naive alternative loses centimetres: that is why the origin exists
    assert np.abs(c64.xyz.astype(np.float32).astype(np.float64) - c64.xyz).max() > 0.05


def test_chunked_read_equals_full_read(tmp_path, rng):
    src = tmp_path / "c.laz"
    random_las(7, 2345, rng).write(src)
    full = tio.read(src)
    chunks = list(tio.iter_chunks(src, chunk_size=1000))
    assert [len(c) for c in chunks] == [1000, 1000, 345]
    assert np.array_equal(np.concatenate([c.xyz for c in chunks]), full.xyz)
    joined = np.concatenate([c.las.points.array for c in chunks])
    assert joined.tobytes() == full.las.points.array.tobytes()


def _cloud(n, rng, origin=(0, 0, 0)):
    xyz = rng.normal(size=(n, 3)) * 3 + np.asarray(origin)
    attrs = {"intensity": rng.integers(0, 4000, n).astype(np.uint16),
             "classification": rng.choice([2, 7, 64, 65], n).astype(np.uint8),
             "red": rng.integers(0, 65535, n).astype(np.uint16),
             "green": rng.integers(0, 65535, n).astype(np.uint16),
             "blue": rng.integers(0, 65535, n).astype(np.uint16)}
    return tio.PointCloud(xyz=xyz, attributes=attrs)


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".txt", ".csv", ".npz", ".parquet", ".laz"])
def test_every_format_round_trips_points_and_attributes(tmp_path, rng, suffix):
    cloud = _cloud(300, rng, origin=(1000.0, 2000.0, 30.0))
    path = tio.write(tmp_path / f"c{suffix}", cloud)
    back = tio.read(path)
    tol = {".laz": 1e-3, ".xyz": 1e-6, ".txt": 1e-6, ".csv": 1e-6}.get(suffix, 1e-9)
    assert np.abs(back.world - cloud.world).max() <= tol
    for name in ("intensity", "classification", "red"):
        assert np.array_equal(np.asarray(back.attributes[name]).astype(np.int64),
                              cloud.attributes[name].astype(np.int64)), (suffix, name)


@pytest.mark.parametrize("text,sep", [("1 2 3\n4 5 6\n", " "), ("1,2,3\n4,5,6\n", ","),
                                      ("x y z\n1 2 3\n4 5 6\n", " "), ("//X,Y,Z\n1,2,3\n4,5,6\n", ",")])
def test_text_with_or_without_header(tmp_path, text, sep):
    p = tmp_path / "p.txt"
    p.write_text(text)
    c = tio.read(p)
    assert np.array_equal(c.xyz, [[1, 2, 3], [4, 5, 6]])


def test_text_columns_named_by_count(tmp_path):
    p = tmp_path / "p.xyz"
    p.write_text("1 2 3 10 20 30\n4 5 6 40 50 60\n")
    c = tio.read(p)
    assert list(c.attributes) == ["red", "green", "blue"]
    assert np.array_equal(c.attributes["blue"], [30, 60])


# ---- bad input: each a clear error naming the file --------------------------------------------

def _assert_names(exc, path):
    assert str(path) in str(exc.value)
    assert isinstance(exc.value, TunnelcleanError)


def test_missing_file(tmp_path):
    with pytest.raises(MissingFileError) as e:
        tio.read(tmp_path / "nope.laz")
    _assert_names(e, tmp_path / "nope.laz")


def test_unknown_extension(tmp_path):
    p = tmp_path / "scan.e57x"
    p.write_text("x")
    with pytest.raises(UnsupportedFormatError) as e:
        tio.read(p)
    _assert_names(e, p)
    assert ".laz" in str(e.value)


@pytest.mark.parametrize("suffix", [".las", ".laz"])
def test_truncated_las(tmp_path, rng, suffix):
    src = tmp_path / f"t{suffix}"
    random_las(6, 5000, rng).write(src)
    data = src.read_bytes()
    src.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptFileError) as e:
        tio.read(src)
    _assert_names(e, src)


def test_corrupt_las_header(tmp_path):
    p = tmp_path / "bad.las"
    p.write_bytes(b"LASF" + b"\x00" * 50 + b"garbage")
    with pytest.raises(CorruptFileError) as e:
        tio.read(p)
    _assert_names(e, p)


def test_truncated_chunked_read_raises_cleanly(tmp_path, rng):
    src = tmp_path / "t.laz"
    random_las(6, 20000, rng).write(src)
    data = src.read_bytes()
    src.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.raises(CorruptFileError):
        for _ in tio.iter_chunks(src, chunk_size=3000):
            pass


def test_zero_points(tmp_path):
    p = tmp_path / "empty.laz"
    laspy.LasData(laspy.LasHeader(point_format=6, version="1.4")).write(p)
    with pytest.raises(EmptyCloudError) as e:
        tio.read(p)
    _assert_names(e, p)
    t = tmp_path / "empty.xyz"
    t.write_text("\n\n")
    with pytest.raises(EmptyCloudError):
        tio.read(t)


def test_nan_and_inf_coordinates(tmp_path):
    t = tmp_path / "nan.xyz"
    t.write_text("1 2 3\n4 nan 6\n")
    with pytest.raises(InvalidCoordinatesError) as e:
        tio.read(t)
    _assert_names(e, t)
    assert "index 1" in str(e.value)
    z = tmp_path / "inf.npz"
    np.savez(z, xyz=np.array([[0, 0, 0], [np.inf, 1, 1.0]]))
    with pytest.raises(InvalidCoordinatesError):
        tio.read(z)


def test_wrong_column_count(tmp_path):
    t = tmp_path / "cols.txt"
    t.write_text("1 2 3\n4 5 6\n7 8\n")
    with pytest.raises(ColumnCountError) as e:
        tio.read(t)
    _assert_names(e, t)
    assert "line 3" in str(e.value)
    t.write_text("1 2 3\n4 5 6 7\n")
    with pytest.raises(ColumnCountError):
        tio.read(t)
    t.write_text("1 2\n3 4\n")
    with pytest.raises(ColumnCountError):
        tio.read(t)


def test_failed_write_leaves_old_file_and_no_partial(tmp_path, rng, monkeypatch):
    cloud = _cloud(100, rng)
    target = tmp_path / "o.laz"
    tio.write(target, cloud)
    before = target.read_bytes()

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(laspy.LasData, "write", boom)
    with pytest.raises(RuntimeError):
        tio.write(target, _cloud(50, rng))
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.laz"]


def test_real_scan_reads_with_every_attribute(real_dir):
    c = tio.read(real_dir / "moshnet-1-1.laz")
    assert len(c) == 1_613_824
    assert {"intensity", "classification", "point_source_id", "gps_time"} <= set(c.attributes)
    assert set(np.unique(c.attributes["point_source_id"])) == set(range(11, 32))
