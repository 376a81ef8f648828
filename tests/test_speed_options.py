"""The speed levers of issue 15 keep what they promise: ``slabs="centre"`` predicts each voxel from
exactly one slab, the one it is central in; ``outputs`` writes only the clouds asked for, the same
points as the full run, on every route."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from tunnelclean.io import read
from tunnelclean.model.patches import make_tile, slab_starts
from tunnelclean.model.predict import _owners, predict_tile
from tunnelclean_schemas.denoise import DenoiseParams
from tunnelclean_schemas.model import model_preset


class SlabIdentity(torch.nn.Module):
    """Scores that name the slab: batch ``g`` position ``b`` puts all its weight on class
    ``g * batch + b``, so the output says which slab each point's prediction came from."""

    def __init__(self, classes: int, batch: int):
        super().__init__()
        self.classes, self.batch, self.calls = classes, batch, 0

    def forward(self, batch):
        b, n = batch["features"].shape[:2]
        out = torch.full((b, n, self.classes), -50.0)
        for j in range(b):
            out[j, :, self.calls * self.batch + j] = 50.0
        self.calls += 1
        return out


def _tile(n: int, rng) -> object:
    th = rng.uniform(0, 2 * np.pi, n)
    return make_tile(np.c_[rng.uniform(0, 20, n), 2.75 * np.cos(th), 2.75 * np.sin(th)])


@pytest.mark.parametrize("stride", [0.5, 0.75, 1.0])
def test_centre_slabs_predict_each_point_from_the_slab_it_is_central_in(rng, stride):
    cfg = model_preset("cpu", num_classes=48, num_points=512, dims=[8, 16], ratios=[4, 4])
    n = 5000
    tile = _tile(n, rng)
    starts = slab_starts(n, cfg.num_points, stride)
    assert len(starts) <= cfg.num_classes
    p = predict_tile(SlabIdentity(cfg.num_classes, 4), tile, cfg, stride=stride, assign="centre")
    slab = p.argmax(axis=1)
    assert np.allclose(p.max(axis=1), 1.0, atol=1e-6)        # one slab each, never an average
    i = np.arange(n)
    assert ((i >= starts[slab]) & (i < starts[slab] + cfg.num_points)).all()   # its own slab
    centre = starts + cfg.num_points / 2
    nearest = np.abs(i[:, None] - centre[None, :]).min(axis=1)
    assert np.allclose(np.abs(i - centre[slab]), nearest)                       # the central one
    assert np.array_equal(slab, _owners(n, starts, cfg.num_points))


def test_vote_slabs_average_the_overlapping_slabs(rng):
    cfg = model_preset("cpu", num_classes=48, num_points=512, dims=[8, 16], ratios=[4, 4])
    p = predict_tile(SlabIdentity(cfg.num_classes, 4), _tile(5000, rng), cfg, stride=0.5)
    # interior points lie in two half-overlapping slabs: their weight is shared between them
    assert (np.isclose(p.max(axis=1), 0.5, atol=1e-6)).mean() > 0.8


def _files(out):
    return sorted(f.name for f in out.iterdir() if f.name != "summary.json")


@pytest.mark.parametrize("stream", ["no", "yes"])
def test_outputs_option_writes_only_the_clouds_asked_for(small_tunnel, tmp_path, stream):
    from tunnelclean.denoise import denoise

    common = dict(input=small_tunnel, method="sor", stream=stream, chunk_size=100_000)
    full = denoise(DenoiseParams(out=tmp_path / "all", **common))
    part = denoise(DenoiseParams(out=tmp_path / "part", outputs=["clean"], **common))
    assert list(part["outputs"]) == ["clean"] and _files(tmp_path / "part") == [part["outputs"]["clean"]]
    a = read(tmp_path / "all" / full["outputs"]["clean"])
    b = read(tmp_path / "part" / part["outputs"]["clean"])
    assert np.array_equal(a.world, b.world)
    assert part["counts_by_class"] == full["counts_by_class"]


def test_outputs_option_on_a_format_written_whole(tube_cloud, tmp_path):
    from tunnelclean.denoise import denoise
    from tunnelclean.io import write

    src = tmp_path / "tube.ply"
    write(src, tube_cloud)
    s = denoise(DenoiseParams(input=src, out=tmp_path / "o", method="sor",
                              outputs=["labelled", "noise"]))
    assert _files(tmp_path / "o") == sorted(s["outputs"].values())
    noise = read(tmp_path / "o" / s["outputs"]["noise"])
    lab = read(tmp_path / "o" / s["outputs"]["labelled"])
    assert len(noise) == int((np.asarray(lab.attributes["classification"]) == 7).sum()) > 0


def test_outputs_option_rejects_unknown_names(tmp_path):
    from pydantic import ValidationError

    with pytest.raises(ValidationError):
        DenoiseParams(input=tmp_path / "x.laz", out=tmp_path / "o", outputs=["labelled", "pretty"])
    with pytest.raises(ValidationError):
        DenoiseParams(input=tmp_path / "x.laz", out=tmp_path / "o", outputs=[])


def test_copc_needs_the_labelled_output(small_tunnel, tmp_path):
    from typer.testing import CliRunner

    from tunnelclean_cli import app

    r = CliRunner().invoke(app, ["denoise", str(small_tunnel), "--out", str(tmp_path / "o"),
                                 "--method", "sor", "--outputs", "clean", "--copc"])
    assert r.exit_code == 2 and "labelled" in r.output
    assert not (tmp_path / "o").exists()                      # refused before any work
