"""Parts tested on their own: the tile plan, the stage cache's folders, the stacked-ensemble
baseline and its command, and the streamed route at several chunk sizes."""
from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from tunnelclean.denoise import denoise
from tunnelclean.geometry.tiling import core_tile, plan_tiles, tile_members
from tunnelclean.io import read, write
from tunnelclean_cli import app
from tunnelclean_schemas.denoise import DenoiseParams


# --- tiling ---------------------------------------------------------------------------------

@pytest.mark.parametrize("s_min,s_max,length", [(0.0, 123.5, 40.0), (-7.0, 13.0, 40.0),
                                                (5.0, 85.0, 40.0), (0.0, 101.0, 40.0),
                                                (0.0, 59.0, 40.0)])
def test_tile_cores_partition_the_tunnel_without_slivers(s_min, s_max, length):
    tiles = plan_tiles(s_min, s_max, length, margin=2.0)
    assert tiles[0].s0 == s_min and tiles[-1].s1 == s_max
    for a, b in zip(tiles, tiles[1:]):
        assert a.s1 == b.s0                                   # no gap, no overlap
    cores = [t.s1 - t.s0 for t in tiles]
    assert min(cores) >= 0.5 * length or len(tiles) == 1     # a short remainder is absorbed
    assert max(cores) < 1.5 * length + 1e-9
    s = np.linspace(s_min - 3, s_max + 3, 5001)
    owner = core_tile(s, tiles)
    assert owner.min() == 0 and owner.max() == len(tiles) - 1
    for t in tiles:
        inside = (s >= t.s0) & (s < t.s1)
        assert np.all(owner[inside] == t.index)
        seen = tile_members(s, t, first=t.index == 0, last=t.index == len(tiles) - 1)
        assert np.all(seen[owner == t.index])                 # a tile sees its whole core ...
        assert not np.any(seen & (s < t.lo) & (t.index > 0))   # ... and margins, not beyond
        assert not np.any(seen & (s >= t.hi) & (t.index < len(tiles) - 1))


def test_tile_plan_refuses_a_non_positive_length():
    with pytest.raises(ValueError, match="positive"):
        plan_tiles(0, 10, 0.0)


# --- the stage cache ------------------------------------------------------------------------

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


# --- the stacked-ensemble baseline ----------------------------------------------------------

@pytest.fixture(scope="module")
def ensemble_data(tmp_path_factory):
    from tunnelclean.synth.batch import synthesize_local
    from tunnelclean_schemas.synth import SynthesizeParams

    root = tmp_path_factory.mktemp("ens")
    ov = {"length": 6.0, "resolution": 0.05, "density.mode": "uniform"}
    for name, n, seed in (("train", 2, 21), ("val", 1, 22)):
        synthesize_local(SynthesizeParams(preset="wuxi", n=n, out=root / name, seed=seed,
                                          workers=1, overrides=ov))
    return root


def test_train_ensemble_command_builds_a_method_that_tells_lining_from_clutter(ensemble_data,
                                                                               tmp_path):
    out = tmp_path / "ens"
    r = CliRunner().invoke(app, ["train-ensemble", "--data", str(ensemble_data / "train"),
                                 "--val", str(ensemble_data / "val"), "--out", str(out),
                                 "--n-train", "3000", "--n-search", "600", "--voxel", "0.08"])
    assert r.exit_code == 0, r.output
    rec = json.loads((out / "record.json").read_text())
    assert rec["scheme"] == "wuxi" and rec["voxel"] == 0.08
    assert rec["trained_on"] == "synthetic data only"
    assert rec["val_miou"] > 0.6                              # chance is about 0.35
    # used as a denoise method on a tunnel it did not see: well above chance on both classes
    val = sorted((ensemble_data / "val").glob("*.laz"))[0]
    s = denoise(DenoiseParams(input=val, out=tmp_path / "run", method="ensemble", model=str(out)))
    truth = read(val).attributes["classification"]
    pred = read(tmp_path / "run" / s["outputs"]["labelled"]).attributes["classification"]
    lining = truth == 64
    kept, removed = np.mean(pred[lining] == 64), np.mean(pred[~lining] != 64)
    assert kept > 0.5 and removed > 0.5 and kept + removed > 1.3


def test_an_ensemble_whose_file_was_replaced_is_refused(ensemble_data, tmp_path):
    from tunnelclean.baselines.ensemble import FILE, EnsembleMethod, train_ensemble
    from tunnelclean.errors import ModelFileError

    out = tmp_path / "ens"
    train_ensemble([ensemble_data / "train"], [ensemble_data / "val"], out, n_train=1000,
                   n_search=300, voxel=0.1)
    assert EnsembleMethod(out).scheme.name == "wuxi"
    (out / FILE).write_bytes((out / FILE).read_bytes()[:-10] + b"0123456789")
    with pytest.raises(ModelFileError, match="checksum"):
        EnsembleMethod(out)


# --- streamed = in memory, at several chunk sizes -------------------------------------------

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


# --- the tunnel's index page ----------------------------------------------------------------

def test_two_runs_finishing_at_once_both_reach_the_index(tmp_path, monkeypatch):
    """Run A lists the runs, then run B completes and rebuilds the index while A is still
    writing: A must not overwrite B's page with its older listing."""
    import threading
    import time

    import tunnelclean.report.html as h

    tunnel = tmp_path / "runs" / "t1"

    def complete(epoch, run_id):
        d = tunnel / epoch / run_id
        d.mkdir(parents=True)
        (d / "run.json").write_text(json.dumps({"status": "complete", "epoch": epoch,
                                                "run_id": run_id, "points": 10}))

    complete("2026-01", "run-a")
    real_runs_of = h._runs_of
    listed = threading.Event()

    def slow_runs_of(base):
        out = real_runs_of(base)
        if threading.current_thread().name == "A":
            listed.set()
            time.sleep(0.5)            # B completes and asks for the index meanwhile
        return out

    monkeypatch.setattr(h, "_runs_of", slow_runs_of)
    a = threading.Thread(target=h.write_tunnel_index, args=(tunnel,), name="A")
    a.start()
    assert listed.wait(10)
    complete("2026-06", "run-b")
    b = threading.Thread(target=h.write_tunnel_index, args=(tunnel,), name="B")
    b.start()
    a.join(10)
    b.join(10)
    page = (tunnel / "index.html").read_text()
    assert "run-a" in page and "run-b" in page
