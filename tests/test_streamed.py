"""The streamed route equals the in-memory one at every chunk size and format."""
from __future__ import annotations

import numpy as np
import pytest
from tunnelclean_schemas.denoise import DenoiseParams

from tunnelclean.denoise import denoise
from tunnelclean.io import read, write


@pytest.mark.parametrize("suffix", [".laz", ".csv", ".parquet"])
@pytest.mark.parametrize("chunk", [10_000, 10_007, 23_999, 24_000, 1_000_000])
def test_streamed_equals_in_memory_at_every_chunk_size(tube_cloud, tmp_path, suffix, chunk):
    """Chunk boundaries anywhere (the smallest chunk, a prime size, one point short of the cloud, the whole cloud,
    more than the cloud): the same labels and the same outputs as the in-memory run."""
    inp = write(tmp_path / f"t{suffix}", tube_cloud)
    mem = denoise(DenoiseParams(input=inp, out=tmp_path / "mem", method="sor", stream="no"))
    st = denoise(DenoiseParams(input=inp, out=tmp_path / "str", method="sor", stream="yes",
                               chunk_size=chunk))
    assert mem["counts_by_class"] == st["counts_by_class"] and st["points"] == len(tube_cloud)
    for kind in ("labelled", "clean", "noise"):
        a = read(tmp_path / "mem" / mem["outputs"][kind])
        b = read(tmp_path / "str" / st["outputs"][kind])
        assert len(a) == len(b) and np.array_equal(a.world, b.world), kind
        assert np.array_equal(np.asarray(a.attributes["classification"]),
                              np.asarray(b.attributes["classification"])), kind
