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
    from schemas.denoise import DenoiseParams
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
