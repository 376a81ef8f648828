"""The denoise pipeline: output invariants, streamed = in memory, tiled = untiled, formats,
bad input leaves nothing behind, flow on Dask = local run."""
from __future__ import annotations

import json

import laspy
import numpy as np
import pytest

from tunnelclean.denoise import denoise
from tunnelclean.denoise.methods import MethodSpec, get_method
from tunnelclean.errors import ModelFileError, NotATunnelError, OutputExistsError
from tunnelclean.io import PointCloud, read, write
from tunnelclean_schemas.denoise import DenoiseParams

#: summary.json's timings_s on every route: one key per stage, named as the stage.
TIMING_KEYS = ("load_method", "ingest", "axis", "tile", "voxel", "inference", "qa", "merge",
               "outputs")


def _run(inp, out, model, **kw):
    return denoise(DenoiseParams(input=inp, out=out, model=str(model), **kw))


def _records_without(las, drop=("classification", "noise_prob")):
    names = [n for n in las.point_format.dimension_names if n not in drop]
    return np.rec.fromarrays([np.asarray(las[n]) for n in names], names=names)


def test_outputs_keep_every_point_in_order_and_partition_it(small_tunnel, tiny_model, tmp_path):
    s = _run(small_tunnel, tmp_path / "o", tiny_model)
    src = laspy.read(small_tunnel)
    lab = laspy.read(tmp_path / "o" / s["outputs"]["labelled"])
    clean = laspy.read(tmp_path / "o" / s["outputs"]["clean"])
    noise = laspy.read(tmp_path / "o" / s["outputs"]["noise"])
    n = len(src.points)
    assert len(lab.points) == n == s["points"]
    # every attribute but classification is unchanged, in input order
    assert np.array_equal(_records_without(lab), _records_without(src))
    assert set(np.unique(lab.classification)) <= {64, 7}
    p = np.asarray(lab.noise_prob)
    assert p.min() >= 0 and p.max() <= 1
    assert np.all((p > 0.5) == (np.asarray(lab.classification) == 7))
    # clean + noise are exactly the input records: none lost, duplicated or moved
    both = np.concatenate([_records_without(clean), _records_without(noise)])
    assert len(clean.points) > 0 and len(noise.points) > 0
    a = np.sort(both.view(np.dtype((np.void, both.itemsize))))
    b = np.sort(_records_without(src).view(np.dtype((np.void, both.itemsize))))
    assert np.array_equal(a, b)
    assert np.all(np.asarray(clean.classification) == 64)
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["counts_by_class"]["lining"] == len(clean.points)
    assert summary["input_sha256"].startswith("sha256:")
    assert set(summary["timings_s"]) == set(TIMING_KEYS) and summary["peak_rss_mb"] > 0


def test_streamed_equals_in_memory(small_tunnel, tiny_model, tmp_path):
    a = _run(small_tunnel, tmp_path / "mem", tiny_model, stream="no", tile_length=12.0)
    b = _run(small_tunnel, tmp_path / "str", tiny_model, stream="yes", tile_length=12.0,
             chunk_size=50_000)
    la = laspy.read(tmp_path / "mem" / a["outputs"]["labelled"])
    lb = laspy.read(tmp_path / "str" / b["outputs"]["labelled"])
    assert len(a["tiles"]) >= 3
    assert la.points.array.tobytes() == lb.points.array.tobytes()
    assert a["qa"] == b["qa"] and a["qa"]["stations_judged"] >= 5


def test_streamed_equals_in_memory_without_a_header_and_both_report_progress(
        small_tunnel, tiny_model, tmp_path):
    """A PLY has no header minimum: the streamed route takes the voxel grid's origin from the
    axis stage's coordinate minimum, the in-memory route from the cloud's; the same grid, the
    same labels. Both routes report one Progress per tile."""
    from tunnelclean.denoise.sequence import Progress

    cloud = read(small_tunnel)
    ply = write(tmp_path / "t.ply", PointCloud(xyz=cloud.world[::3]))
    seen = {"no": [], "yes": []}
    runs = {s: denoise(DenoiseParams(input=ply, out=tmp_path / s, model=str(tiny_model),
                                     stream=s, tile_length=12.0, chunk_size=20_000),
                       progress=seen[s].append) for s in ("no", "yes")}
    assert runs["no"]["voxel"] is not None and runs["no"]["voxels"] == runs["yes"]["voxels"]
    a = read(tmp_path / "no" / runs["no"]["outputs"]["labelled"])
    b = read(tmp_path / "yes" / runs["yes"]["outputs"]["labelled"])
    assert np.array_equal(np.asarray(a.attributes["classification"]),
                          np.asarray(b.attributes["classification"]))
    assert runs["no"]["counts_by_code"] == runs["yes"]["counts_by_code"]
    n = len(runs["no"]["tiles"])
    stages = [Progress(name, k) for name in ("ingest", "axis", "tiles") for k in (0, 1)]
    tail = [Progress(name, k) for name in ("guard", "merge", "outputs") for k in (0, 1)]
    for s in ("no", "yes"):      # every stage from its start, each tile's inference as it ends
        staged = [e for e in seen[s] if e.stage != "slabs"]
        assert staged == stages + [Progress("inference", i, n) for i in range(0, n + 1)] + tail, s
        slabs = [e for e in seen[s] if e.stage == "slabs"]       # and the slabs within a tile
        assert sum(e.done == e.total for e in slabs) == n
    assert seen["no"] == seen["yes"]


def test_tiled_agrees_with_untiled(small_tunnel, tiny_model, tmp_path):
    from tunnelclean.denoise.arrays import grid_origin_of, segment_points
    from tunnelclean.geometry.axis import fit_centreline

    one = _run(small_tunnel, tmp_path / "one", tiny_model, tile_length=100.0)
    assert len(one["tiles"]) == 1
    # the untiled route: the method on the whole cloud directly
    cloud = read(small_tunnel)
    xyz = cloud.world
    method = get_method(MethodSpec(model=str(tiny_model)))
    from tunnelclean.denoise.arrays import decide
    from tunnelclean.geometry.axis import axis_sample_step

    cl = fit_centreline(xyz[:: axis_sample_step(len(xyz))])
    pr, _ = segment_points(method, xyz, cl.to_local(xyz), {}, method.voxel,
                           grid_origin_of(small_tunnel), seed=0)
    codes, _, _ = decide(pr, method.scheme)
    tiled = laspy.read(tmp_path / "one" / one["outputs"]["labelled"]).classification
    assert np.array_equal(np.asarray(tiled), codes)
    # short tiles change only the context at the seams
    many = _run(small_tunnel, tmp_path / "many", tiny_model, tile_length=10.0, margin=2.0)
    assert len(many["tiles"]) == 3
    small = laspy.read(tmp_path / "many" / many["outputs"]["labelled"]).classification
    assert np.mean(np.asarray(small) == np.asarray(tiled)) > 0.97


def test_other_formats_round_trip(small_tunnel, tiny_model, tmp_path):
    cloud = read(small_tunnel)
    ply = write(tmp_path / "t.ply", PointCloud(xyz=cloud.world[::4],
                                                 attributes={"intensity": np.arange(len(cloud))[::4]
                                                             .astype(np.float64)}))
    s = _run(ply, tmp_path / "o", tiny_model)
    assert s["outputs"]["labelled"] == "t.labelled.ply"
    lab = read(tmp_path / "o" / "t.labelled.ply")
    assert len(lab) == len(cloud.world[::4])
    assert np.allclose(lab.world, cloud.world[::4])
    assert np.array_equal(lab.attributes["intensity"], np.arange(len(cloud))[::4])


def _same_cloud(a, b, where):
    assert len(a) == len(b), where
    assert np.array_equal(a.world, b.world), where
    assert sorted(a.attributes) == sorted(b.attributes), where
    for k in a.attributes:
        assert np.array_equal(np.asarray(a.attributes[k]), np.asarray(b.attributes[k])), (where, k)


@pytest.mark.parametrize("suffix", [".ply", ".pcd", ".xyz", ".txt", ".csv", ".pts", ".npz",
                                    ".parquet", ".laz"])
def test_streamed_outputs_hold_every_chunk_in_every_format(tube_cloud, tmp_path, suffix):
    """Chunks of 10,000 of a 24,000-point cloud: each output holds all of them, point for point
    as the in-memory run writes it."""
    inp = write(tmp_path / f"t{suffix}", tube_cloud)
    mem = denoise(DenoiseParams(input=inp, out=tmp_path / "mem", method="sor", stream="no"))
    st = denoise(DenoiseParams(input=inp, out=tmp_path / "str", method="sor", stream="yes",
                               chunk_size=10_000))
    n = len(tube_cloud)
    assert mem["points"] == st["points"] == n
    assert mem["counts_by_class"] == st["counts_by_class"]
    assert 0 < st["counts_by_class"]["noise"] < n // 10
    kept = {}
    for kind in ("labelled", "clean", "noise"):
        a = read(tmp_path / "mem" / mem["outputs"][kind])
        b = read(tmp_path / "str" / st["outputs"][kind])
        _same_cloud(a, b, kind)
        kept[kind] = len(b)
    assert kept["labelled"] == n == kept["clean"] + kept["noise"]
    assert kept["noise"] == st["counts_by_class"]["noise"]
    lab = read(tmp_path / "str" / st["outputs"]["labelled"])
    assert np.allclose(lab.world, tube_cloud.world, atol=1e-3 if suffix == ".laz" else 1e-6)
    assert np.array_equal(np.asarray(lab.attributes["intensity"]), tube_cloud.attributes["intensity"])
    assert sorted(p.name for p in (tmp_path / "str").iterdir()) == sorted(
        [*st["outputs"].values(), "summary.json"])


def test_streamed_run_in_a_folder_named_like_a_tile(tube_cloud, tmp_path):
    """Stage files are named from their own names, not by editing the whole path."""
    inp = write(tmp_path / "t.laz", tube_cloud)
    out = tmp_path / "tile_runs" / "tile_out"
    s = denoise(DenoiseParams(input=inp, out=out, method="sor", stream="yes", chunk_size=10_000,
                              tile_length=3.0, margin=0.5))
    assert len(s["tiles"]) >= 3 and s["points"] == len(tube_cloud)
    assert len(read(out / s["outputs"]["labelled"])) == len(tube_cloud)


@pytest.mark.parametrize("shape", ["plane", "ball", "few"])
def test_not_a_tunnel_fails_cleanly(tmp_path, tiny_model, rng, shape):
    n = 20_000 if shape != "few" else 50
    if shape == "plane":
        xyz = np.c_[rng.random((n, 2)) * 20, np.zeros(n)]
    else:
        xyz = rng.normal(size=(n, 3))
        xyz /= np.linalg.norm(xyz, axis=1, keepdims=True)
    inp = write(tmp_path / f"{shape}.laz", PointCloud(xyz=xyz * 3))
    out = tmp_path / "out"
    with pytest.raises(NotATunnelError, match=f"{shape}.laz: "):    # the message names the file
        _run(inp, out, tiny_model)
    assert not out.exists() or not any(out.iterdir())
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


def test_existing_output_and_bad_model(small_tunnel, tiny_model, tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(OutputExistsError, match="--overwrite"):
        _run(small_tunnel, out, tiny_model)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    bad = tmp_path / "badmodel"
    bad.mkdir()
    (bad / "record.json").write_text((tiny_model / "record.json").read_text())
    (bad / "model.pt").write_bytes(b"\x00corrupt")
    with pytest.raises(ModelFileError, match="model.pt"):
        _run(small_tunnel, tmp_path / "o2", bad)
    assert not (tmp_path / "o2").exists() or not any((tmp_path / "o2").iterdir())


def test_interrupted_run_leaves_nothing_that_looks_complete(small_tunnel, tiny_model, tmp_path,
                                                            monkeypatch):
    import tunnelclean.denoise.arrays as ops_mod

    calls = {"n": 0}
    real = ops_mod.predict_voxels

    def dying(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt("killed mid-inference")
        return real(*a, **k)

    monkeypatch.setattr(ops_mod, "predict_voxels", dying)
    with pytest.raises(KeyboardInterrupt):
        _run(small_tunnel, tmp_path / "o", tiny_model, tile_length=10.0)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
    assert not [p for p in tmp_path.iterdir() if "partial" in p.name]


def test_model_loaded_once_per_process(tiny_model):
    spec = MethodSpec(model=str(tiny_model))
    assert get_method(spec) is get_method(spec)


# about 35 s; inspect's default engine runs this flow on Dask in the default set
@pytest.mark.slow       # in make test-slow and CI
@pytest.mark.server
def test_flow_on_dask_matches_local_run(small_tunnel, tiny_model, tmp_path, prefect_server):
    from tunnelclean_flows.denoise import run_denoise

    local = _run(small_tunnel, tmp_path / "local", tiny_model, tile_length=12.0)
    flow = run_denoise(DenoiseParams(input=small_tunnel, out=tmp_path / "flow",
                                     model=str(tiny_model), tile_length=12.0, workers=2))
    a = laspy.read(tmp_path / "local" / local["outputs"]["labelled"])
    b = laspy.read(tmp_path / "flow" / flow["outputs"]["labelled"])
    assert a.points.array.tobytes() == b.points.array.tobytes()
    assert flow["counts_by_class"] == local["counts_by_class"]
    # the guard sees the same voxels and predictions on both routes
    assert flow["qa"] == local["qa"]
    # the flow's summary says what the streamed CLI route says about the same input
    streamed = _run(small_tunnel, tmp_path / "streamed", tiny_model, tile_length=12.0,
                    stream="yes")
    same = ("points", "counts_by_class", "counts_by_code", "scheme", "voxel", "voxels", "axis",
            "tiles", "streamed", "warnings", "qa", "outputs", "input_sha256", "kept_classes")
    assert {k: flow[k] for k in same} == {k: streamed[k] for k in same}
    # the three routes write the same files, byte for byte, and time the same stages
    for kind in ("labelled", "clean", "noise"):
        files = {(tmp_path / r / s["outputs"][kind]).read_bytes()
                 for r, s in (("local", local), ("streamed", streamed), ("flow", flow))}
        assert len(files) == 1, kind
    assert set(local["timings_s"]) == set(streamed["timings_s"]) == set(flow["timings_s"]) \
        == set(TIMING_KEYS)
    # its stage cache outlives the run, beside the output folder where a later run finds it
    cache = tmp_path / ".flow.cache"
    assert cache.is_dir() and any(cache.iterdir())


def test_shipped_models_load_for_their_methods():
    from tunnelclean.denoise.methods import MethodSpec
    from tunnelclean.model.method import NetworkMethod

    pt = NetworkMethod(MethodSpec(method="point-transformer", model="wuxi", device="cpu"))
    assert pt.model_dir.name == "wuxi-pt" and pt.cfg.aggregator == "point_transformer"
    net = NetworkMethod(MethodSpec(method="randla", model="dpt", device="cpu"))
    assert net.model_dir.name == "dpt" and net.scheme.name == "dpt" and net.voxel == 0.05
    default = NetworkMethod(MethodSpec(device="cpu"))      # the default model: any tunnel, 4 classes
    assert default.model_dir.name == "tunnel" and default.scheme.name == "full"
    assert default.cfg.frame == "section" and "envelope" in default.cfg.features
    assert default.record["trained_on"].startswith("synthetic data only")
    with pytest.raises(ModelFileError, match="not what --method randla needs"):
        NetworkMethod(MethodSpec(method="randla", model="wuxi-pt", device="cpu"))


def test_one_voxel_decision_and_keys_that_chain():
    """Every route decides the voxel size with one function; a stage's key holds its own
    parameters and its upstream keys, so a change reaches downstream only."""
    from tunnelclean.denoise.sequence import (AxisStage, TileFile, TileStage, VoxelResult,
                                              VoxelStage, decide_voxel, relocated)
    from tunnelclean_schemas.denoise import SENSOR_VOXEL

    assert decide_voxel(0.05, "randla", 0.04, "tls") == 0.05          # as asked
    assert decide_voxel(None, "sor", None, "tls") is None              # filters: every point
    assert decide_voxel(None, "randla", 0.03, "tls") == 0.03           # the model's
    assert decide_voxel(None, "randla", None, "photogrammetry") == SENSOR_VOXEL["photogrammetry"]
    ax = AxisStage("t.laz", "sha256:ab", "auto", 100_000)
    assert ax.key == AxisStage("t.laz", "sha256:ab", "auto", 50_000).key   # chunks: same axis
    assert ax.key != AxisStage("t.laz", "sha256:cd", "auto", 100_000).key
    t40 = TileStage("t.laz", ax.key, 40.0, 2.0, 100_000, ("xyz",))
    t20 = TileStage("t.laz", ax.key, 20.0, 2.0, 100_000, ("xyz",))
    assert t40.key != t20.key and t40.key.startswith("tile-")
    v = [VoxelStage(t.key, 0, 0.04, [0.0, 0.0, 0.0]) for t in (t40, t20)]
    assert v[0].key != v[1].key
    moved = relocated(VoxelResult("/a/.tmp-1/voxels_00000.npz", 7), "/a/.tmp-1", "/a/final")
    assert moved == VoxelResult("/a/final/voxels_00000.npz", 7)
    assert relocated(TileFile(0, "/a/.tmp-1/t.npz", 3, {"index": 0}), "/a/.tmp-1", "/b").path == "/b/t.npz"
