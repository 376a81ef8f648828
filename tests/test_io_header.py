"""One read of a LAS header per file version: tunnelclean.io.las.read_header opens the file once
however many stages ask (run mode, ingest, grid origin, tile count, outputs, disk room), and
reads it again once the file changes."""
from __future__ import annotations

import os
from pathlib import Path

import laspy
import numpy as np
import pytest

from tunnelclean.io import PointCloud, write
from tunnelclean.io.las import read_header


class _Opens:
    """Counts ``laspy.open`` for reading, per file: those that read points and those that
    only read the header (opened and closed without reading a point)."""

    def __init__(self, monkeypatch):
        self.header_only: dict[Path, int] = {}
        self.with_points: dict[Path, int] = {}
        real = laspy.open

        def counting(source, mode="r", *args, **kw):
            reader = real(source, mode, *args, **kw)
            if mode != "r" or not isinstance(source, (str, os.PathLike)):
                return reader
            return _Spy(reader, Path(source).resolve(), self)

        monkeypatch.setattr(laspy, "open", counting)

    def header_opens(self, path) -> int:
        return self.header_only.get(Path(path).resolve(), 0)

    def point_opens(self, path) -> int:
        return self.with_points.get(Path(path).resolve(), 0)


class _Spy:
    def __init__(self, reader, path, opens):
        self._reader, self._path, self._opens, self._points = reader, path, opens, False

    def __getattr__(self, name):
        if name in ("read", "read_points", "chunk_iterator", "seek"):
            self._points = True
        return getattr(self._reader, name)

    def __enter__(self):
        self._reader.__enter__()
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def close(self):
        if self._reader is not None:
            book = self._opens.with_points if self._points else self._opens.header_only
            book[self._path] = book.get(self._path, 0) + 1
            self._reader.close()
            self._reader = None


def _las(path, n, rng):
    xyz = rng.uniform(0, 10, (n, 3)) + [512000.0, 5402000.0, 200.0]
    return write(path, PointCloud(xyz=xyz))


def test_repeated_reads_open_the_file_once(tmp_path, rng, monkeypatch):
    opens = _Opens(monkeypatch)
    path = _las(tmp_path / "a.laz", 1000, rng)
    first = read_header(path)
    for _ in range(4):
        assert read_header(path).point_count == 1000
    assert read_header(Path(os.path.relpath(path))).point_count == 1000   # the same file
    assert opens.header_opens(path) == 1
    # each caller gets its own copy: a change to one never reaches the next
    first.offsets = np.array([1.0, 2.0, 3.0])
    first.point_count = 7
    again = read_header(path)
    assert again.point_count == 1000
    assert np.array_equal(again.offsets, laspy.read(path).header.offsets)
    assert opens.header_opens(path) == 1


def test_a_changed_file_is_read_again(tmp_path, rng, monkeypatch):
    opens = _Opens(monkeypatch)
    path = _las(tmp_path / "a.las", 1000, rng)
    assert read_header(path).point_count == 1000
    _las(path, 1500, rng)                       # replaced (atomic write: new file, new size)
    assert read_header(path).point_count == 1500
    assert opens.header_opens(path) == 2
    # rewritten in place with the same size: the modification time tells
    raw = bytearray(path.read_bytes())
    with laspy.open(path) as r:
        at = int(r.header.offset_to_point_data)
    raw[at:at + 4] = b"\0\0\0\0"
    st = path.stat()
    with open(path, "r+b") as f:
        f.write(raw)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    opens.header_only.clear()
    read_header(path)
    assert opens.header_opens(path) == 1
    # another file is another entry
    other = _las(tmp_path / "b.las", 10, rng)
    assert read_header(other).point_count == 10 and read_header(path).point_count == 1500


def test_a_damaged_file_still_raises_each_time(tmp_path):
    from tunnelclean.errors import CorruptFileError

    bad = tmp_path / "bad.las"
    bad.write_bytes(b"LASF" + b"\0" * 50)
    for _ in range(2):
        with pytest.raises(CorruptFileError, match="bad.las"):
            read_header(bad)
    with pytest.raises(CorruptFileError, match="missing.las"):
        read_header(tmp_path / "missing.las")


@pytest.mark.parametrize("stream", ["no", "yes", "auto"])
def test_a_denoise_run_opens_its_inputs_header_once(tube_cloud, tmp_path, monkeypatch, stream):
    from tunnelclean.denoise import denoise
    from tunnelclean_schemas.denoise import DenoiseParams

    inp = write(tmp_path / "tube.laz", tube_cloud)
    opens = _Opens(monkeypatch)
    s = denoise(DenoiseParams(input=inp, out=tmp_path / "out", method="sor", stream=stream,
                              chunk_size=10_000))
    assert s["points"] == len(tube_cloud)
    assert opens.header_opens(inp) == 1
    if stream == "yes":
        assert opens.point_opens(inp) >= 1          # the chunks are read through the spy too
