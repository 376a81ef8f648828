"""The segmentation-method contract: every shipped method keeps it, and a method that breaks it
is refused when it is loaded, with an error naming it, before any tile is segmented."""
from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

import tunnelclean.baselines as baselines
from tunnelclean.baselines.filters import OutlierFilter, RadiusFilter, SORFilter
from tunnelclean.denoise import denoise
from tunnelclean.denoise.methods import MethodSpec, SegmentationMethod, check_method, get_method
from tunnelclean.errors import MethodContractError
from tunnelclean.labels import get_scheme
from tunnelclean_cli import app
from tunnelclean_schemas.denoise import DenoiseParams

#: Every method with the models that ship for it (point-transformer: the shipped wuxi-pt;
#: unrolled: tunnel-unrolled).
SHIPPED = [("randla", "tunnel"), ("unrolled", "tunnel"), ("randla", "wuxi"), ("randla", "dpt"),
           ("point-transformer", "wuxi"), ("point-transformer", "dpt"), ("ensemble", "wuxi"),
           ("ensemble", "dpt"), ("geometric", "wuxi"), ("sor", "tunnel"), ("radius", "tunnel")]


@pytest.fixture(autouse=True)
def _fresh_methods():
    get_method.cache_clear()
    yield
    get_method.cache_clear()


@pytest.mark.parametrize("method,model", SHIPPED)
def test_every_shipped_method_keeps_the_contract(method, model, rng):
    m = get_method(MethodSpec(method=method, model=model, device="cpu"))
    assert isinstance(m, SegmentationMethod)
    assert check_method(m, method) is m
    rec = m.describe()
    assert rec["method"] == method and rec["scheme"] == m.scheme.name
    json.dumps(rec)
    assert m.features[0] == "xyz" and (m.voxel is None or m.voxel > 0)
    # a small tube: one row of probabilities per point, one column per class of the scheme
    n = 600
    th = rng.uniform(-2.5, 2.5, n)
    local = np.c_[rng.uniform(0, 6, n), 2.75 * np.cos(th), 2.75 * np.sin(th)].astype(np.float32)
    extra = {"envelope": np.ones(n, np.float32), "scale": np.ones(n, np.float32),
             "height": local[:, 2].copy(), "normals": np.tile([0, 0, 1.0], (n, 1)).astype(np.float32),
             "rgb": np.full((n, 3), 128, np.float32), "intensity": np.ones(n, np.float32)}
    p = m.predict(local, local.astype(np.float64) + 1000.0,
                  {k: extra[k] for k in m.features if k in extra}, seed=0)
    assert p.shape == (n, m.scheme.num_classes)
    assert np.allclose(p.sum(axis=1), 1.0, atol=1e-4)


def test_sor_and_radius_share_one_base():
    sor, rad = SORFilter(10, 1.0), RadiusFilter(8, 0.1)
    assert isinstance(sor, OutlierFilter) and isinstance(rad, OutlierFilter)
    assert type(sor).predict is type(rad).predict is OutlierFilter.predict
    # summary.json records them as before the base class
    assert sor.describe() == {"method": "sor", "k": 10, "sigma": 1.0, "scheme": "filter"}
    assert rad.describe() == {"method": "radius", "nb_points": 8, "radius": 0.1,
                              "scheme": "filter"}


class _Broken:
    """A method as they were duck-typed before the contract: ``describe`` a dict, no features."""

    def __init__(self):
        self.scheme = get_scheme("filter")
        self.voxel = None
        self.describe = {"method": "sor"}
        self.calls = 0

    def predict(self, local, world, extra, seed=0):
        self.calls += 1
        raise AssertionError("a broken method must be refused before it segments a tile")


class _WrongMembers(OutlierFilter):
    method = "sor"
    voxel = -1.0
    features = ["xyz", "colour"]

    def __init__(self):
        super().__init__()
        self.scheme = "filter"

    def predict(self, local):
        raise AssertionError("never called")


def test_a_method_that_breaks_the_contract_is_refused_at_load(monkeypatch):
    broken = _Broken()
    monkeypatch.setattr(baselines, "sor_filter", lambda spec: broken)
    with pytest.raises(MethodContractError, match=r"method 'sor' \(_Broken\).*has no features"):
        get_method(MethodSpec(method="sor"))

    monkeypatch.setattr(baselines, "sor_filter", lambda spec: _WrongMembers())
    with pytest.raises(MethodContractError) as e:
        get_method(MethodSpec(method="sor"))
    msg = str(e.value)
    assert "method 'sor' (_WrongMembers)" in msg
    for what in ("scheme is a str", "voxel is -1.0", "features is ['xyz', 'colour']",
                 "predict does not take"):
        assert what in msg


def test_the_run_stops_at_load_before_any_tile(monkeypatch, tube, tmp_path):
    broken = _Broken()
    monkeypatch.setattr(baselines, "sor_filter", lambda spec: broken)
    with pytest.raises(MethodContractError, match="'sor'"):
        denoise(DenoiseParams(input=tube, out=tmp_path / "o", method="sor"))
    assert broken.calls == 0
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())
    # the command line prints it as one line, exit status 2
    r = CliRunner().invoke(app, ["denoise", str(tube), "--out", str(tmp_path / "c"),
                                 "--method", "sor"])
    assert r.exit_code == 2 and "does not keep the segmentation-method contract" in r.output
    assert broken.calls == 0


@pytest.fixture
def tube(tube_cloud, tmp_path):
    from tunnelclean.io import write

    return write(tmp_path / "t.laz", tube_cloud)
