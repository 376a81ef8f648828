"""The stage cache's folders: reused only while complete and unchanged, never half-built."""
from __future__ import annotations

import pytest


def test_a_cache_folder_is_reused_only_while_complete_and_unchanged(tmp_path):
    from tunnelclean_tasks.cached_stages import COMPLETE, _Building, damage, is_built

    final = tmp_path / "voxel" / "abc123"
    assert damage(final) == "not built"
    with _Building(str(final)) as tmp:
        (tmp / "voxels.npz").write_bytes(b"x" * 100)
        (tmp / "meta.json").write_text("{}")
        assert not is_built(final)                           # nothing visible while building
    assert is_built(final) and (final / COMPLETE).exists()
    assert not any(p.name.startswith(".abc123.tmp") for p in final.parent.iterdir())
    (final / "meta.json").write_text('{"changed": 1}')
    assert "meta.json changed size" in damage(final)
    (final / "meta.json").unlink()
    assert damage(final) == "meta.json is gone"
    (final / COMPLETE).write_text("not json")
    assert "no file record" in damage(final)


def test_a_failed_build_leaves_no_folder(tmp_path):
    from tunnelclean_tasks.cached_stages import _Building, damage

    final = tmp_path / "infer" / "k1"
    with pytest.raises(RuntimeError):
        with _Building(str(final)) as tmp:
            (tmp / "half.npy").write_bytes(b"12")
            raise RuntimeError("killed mid-stage")
    assert damage(final) == "not built"
    assert list(final.parent.iterdir()) == []
