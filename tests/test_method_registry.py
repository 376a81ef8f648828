"""The method table (:mod:`tunnelclean_schemas.methods`) is the one place a method is declared:
a method registered here, in the test, runs through denoise, the command line and the
evaluation and gives its own labels; a name not in the table is refused, with the table's
names; each entry's options are the keys its spec carries, and the built-ins' specs (their
stage-cache keys) are as before the table."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from pydantic import ValidationError
from typer.testing import CliRunner

from tunnelclean.denoise import denoise
from tunnelclean.denoise.methods import MethodSpec, get_method
from tunnelclean.denoise.sequence import decide_voxel, method_spec
from tunnelclean.errors import ConfigError
from tunnelclean.evaluation import evaluate, label, method_params
from tunnelclean.io import PointCloud, read, write
from tunnelclean.labels import get_scheme
from tunnelclean.metrics import confusion
from tunnelclean_cli import app
from tunnelclean_schemas.denoise import DenoiseParams
from tunnelclean_schemas.evaluate import EvaluateParams
from tunnelclean_schemas.methods import (BUILTIN, REGISTRY, SHARED_OPTIONS, MethodEntry,
                                         method_entry, register, unregister)

#: The toy's threshold: points whose height (file frame, m) is below it are noise.
BELOW = 199.0
SHIPPED = "randla, point-transformer, unrolled, ensemble, geometric, sor, radius"


class BelowHeight:
    """A toy method: every point below ``height`` (m) is noise, the rest lining."""

    voxel = None
    features = ("xyz",)
    record = None

    def __init__(self, height: float):
        self.height = height
        self.scheme = get_scheme("filter")

    def describe(self) -> dict:
        return {"method": "toy", "height": self.height, "scheme": self.scheme.name}

    def predict(self, local, world, extra, seed=0) -> np.ndarray:
        noise = world[:, 2] < self.height
        p = np.zeros((len(world), 2), dtype=np.float32)
        p[~noise, 0] = 1.0
        p[noise, 1] = 1.0
        return p


@pytest.fixture
def toy():
    get_method.cache_clear()
    entry = register(MethodEntry("toy", "point-filter", lambda spec: BelowHeight(BELOW),
                                 label="below the height"))
    yield entry
    REGISTRY.pop("toy", None)
    get_method.cache_clear()


@pytest.fixture
def labelled_tube(tube_cloud, tmp_path):
    """The tube with its truth: the wall lining (64), the stray points inside noise (7)."""
    world = tube_cloud.xyz + tube_cloud.origin
    stray = np.abs(np.hypot(world[:, 1] - 5402000.0, world[:, 2] - 200.0) - 2.75) > 0.05
    codes = np.where(stray, 7, 64).astype(np.uint8)
    cloud = PointCloud(xyz=tube_cloud.xyz, origin=tube_cloud.origin,
                       attributes={**tube_cloud.attributes, "classification": codes})
    return write(tmp_path / "tube.laz", cloud)


def _expected(path) -> np.ndarray:
    return np.where(read(path).world[:, 2] < BELOW, 7, 64)


def test_the_table_imports_no_method(tmp_path):
    """The schemas read the table: importing it loads no method's module, torch nor open3d."""
    code = ("import sys, tunnelclean_schemas.denoise, tunnelclean_schemas.methods; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('torch', 'open3d', "
            "'sklearn') or m.startswith(('tunnelclean.baselines', 'tunnelclean.model'))))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "[]"


def test_a_registered_method_runs_through_denoise_and_the_cli(toy, labelled_tube, tmp_path):
    s = denoise(DenoiseParams(input=labelled_tube, out=tmp_path / "o", method="toy"))
    want = _expected(labelled_tube)
    assert 0.1 < np.mean(want == 7) < 0.5
    got = read(tmp_path / "o" / s["outputs"]["labelled"]).attributes["classification"]
    assert np.array_equal(got, want)
    assert s["voxel"] is None                  # a point filter sees every point
    assert s["method"] == {"method": "toy", "height": BELOW, "scheme": "filter"}
    assert len(read(tmp_path / "o" / s["outputs"]["clean"])) == int(np.sum(want == 64))
    # the command line takes it too: its choices are the table's
    r = CliRunner().invoke(app, ["denoise", str(labelled_tube), "--out", str(tmp_path / "c"),
                                 "--method", "toy"])
    assert r.exit_code == 0, r.output
    cli = json.loads((tmp_path / "c" / "summary.json").read_text())
    got = read(tmp_path / "c" / cli["outputs"]["labelled"]).attributes["classification"]
    assert np.array_equal(got, want)


def test_a_registered_method_runs_through_the_evaluation(toy, labelled_tube, tmp_path):
    assert method_params("toy", "wuxi", {}) == {"method": "toy", "model": "wuxi"}
    assert label("toy") == "below the height"
    res = evaluate(EvaluateParams(clouds=[labelled_tube], out=tmp_path / "e", scheme="wuxi",
                                  methods=["toy"], figures=False, isolate=False))
    (row,) = res["rows"]
    assert row["method"] == "below the height"
    scheme = get_scheme("wuxi")
    truth = scheme.codes_to_index(read(labelled_tube).attributes["classification"])
    pred = scheme.codes_to_index(_expected(labelled_tube))
    assert json.loads(row["confusion"]) == confusion(truth, pred, 2).tolist()
    assert row["oa"] == pytest.approx(np.mean(truth == pred))
    assert row["points"] == len(truth)


def test_unregistered_names_are_refused_naming_the_registered_ones(toy, tmp_path, tube_cloud):
    listed = f"registered: {SHIPPED}, toy"
    with pytest.raises(ValidationError, match=f"no such method 'nope'; {listed}"):
        DenoiseParams.model_validate({"input": write(tmp_path / "t.laz", tube_cloud),
                                      "out": tmp_path / "o", "method": "nope"})
    with pytest.raises(ConfigError, match=f"no such method 'nope'; {listed}"):
        get_method(MethodSpec(method="nope"))
    with pytest.raises(ValidationError, match=f"no such method 'nope'; {listed}"):
        EvaluateParams(clouds=[], out=tmp_path / "e", methods=["sor:10:1", "nope@wuxi"])
    with pytest.raises(ValidationError, match=r"'sor:1:2:3': 3 options given, sor takes at most "
                       r"2 \(write sor:sor_k:sor_sigma\)"):
        EvaluateParams(clouds=[], out=tmp_path / "e", methods=["sor:1:2:3"])
    r = CliRunner().invoke(app, ["denoise", str(tmp_path / "t.laz"), "--out", str(tmp_path / "c"),
                                 "--method", "nope"])
    assert r.exit_code == 2 and "no such method 'nope'" in r.output and SHIPPED in r.output
    # the JSON schema (Prefect's forms) lists the table as it is
    assert DenoiseParams.model_json_schema()["properties"]["method"]["enum"] == \
        [*SHIPPED.split(", "), "toy"]
    unregister("toy")
    with pytest.raises(ConfigError, match=f"no such method 'toy'; registered: {SHIPPED}$"):
        method_entry("toy")


def test_a_bad_registration_is_refused():
    with pytest.raises(ConfigError, match="'sor' is registered already"):
        register(MethodEntry("sor", "point-filter", "tunnelclean.baselines:sor_filter"))
    with pytest.raises(ConfigError, match="method name 'a:b'"):
        register(MethodEntry("a:b", "point-filter", "tunnelclean.baselines:sor_filter"))
    with pytest.raises(ConfigError, match="kind 'voxel' is none of network, voxel-classifier"):
        register(MethodEntry("x", "voxel", "tunnelclean.baselines:sor_filter"))
    with pytest.raises(ConfigError, match="neither a callable nor 'package.module:attr'"):
        register(MethodEntry("x", "point-filter", "tunnelclean.baselines.sor_filter"))
    with pytest.raises(ConfigError, match=r"token gives \['sor_k'\], not among its options"):
        register(MethodEntry("x", "point-filter", "tunnelclean.baselines:sor_filter",
                             token=("sor_k",)))
    assert "x" not in REGISTRY and "a:b" not in REGISTRY


@pytest.mark.parametrize("factory,problem", [
    ("tunnelclean.baselines:no_such", "tunnelclean.baselines has no no_such"),
    ("tunnelclean.no_such_module:f", "there is no module tunnelclean.no_such_module")])
def test_a_constructor_that_does_not_import_names_the_entry(factory, problem):
    get_method.cache_clear()
    register(MethodEntry("broken", "point-filter", factory))
    try:
        with pytest.raises(ConfigError, match=f"method 'broken': its constructor '{factory}' does "
                           f"not import \\({problem}\\)"):
            get_method(MethodSpec(method="broken"))
    finally:
        unregister("broken")
        get_method.cache_clear()


def test_the_kind_decides_the_voxel_grid(toy):
    register(MethodEntry("toy-voxels", "voxel-classifier", lambda spec: None))
    try:
        assert decide_voxel(None, "toy", None, "tls") is None
        assert decide_voxel(None, "toy-voxels", None, "tls") == 0.04
        assert decide_voxel(None, "toy-voxels", 0.02, "tls") == 0.02
        assert decide_voxel(0.05, "toy", None, "tls") == 0.05
    finally:
        unregister("toy-voxels")
    assert [decide_voxel(None, e.name, 0.03, "tls") for e in BUILTIN] == \
        [0.03, 0.03, 0.03, 0.03, None, None, None]


def _before_the_table(p) -> dict:
    """The options every spec carried before the table (their stage-cache keys)."""
    opts = {"sor_k": p.sor_k, "sor_sigma": p.sor_sigma, "radius_nb": p.radius_nb,
            "radius_r": p.radius_r, "geometric_threshold": p.geometric_threshold,
            "ensemble_model": p.ensemble_model}
    if p.trust_pickle:
        opts["trust_pickle"] = True
    return opts


@pytest.mark.parametrize("trust", [False, True])
def test_each_entry_declares_the_options_its_spec_carries(toy, trust):
    for entry in REGISTRY.values():
        p = DenoiseParams.model_construct(method=entry.name, trust_pickle=trust, sor_k=7,
                                          radius_r=0.2, ensemble_model="e")
        carried = set(json.loads(method_spec(p).options))
        flags_off = {k for k in entry.options if getattr(p, k) is False}
        assert carried == set(entry.options) - flags_off, entry.name
    assert json.loads(method_spec(DenoiseParams.model_construct(method="toy")).options) == {}


@pytest.mark.parametrize("change", [{}, {"trust_pickle": True},
                                    {"sor_k": 5, "radius_r": 0.3, "ensemble_model": "m"}])
def test_the_built_ins_keep_their_specs_and_cache_keys(change):
    assert [e.options for e in BUILTIN] == [SHARED_OPTIONS] * len(BUILTIN)
    for entry in BUILTIN:
        p = DenoiseParams.model_construct(method=entry.name, **change)
        assert method_spec(p).options == json.dumps(_before_the_table(p), sort_keys=True)
    plain = DenoiseParams.model_construct(method="sor")
    assert method_spec(plain).options == ('{"ensemble_model": null, "geometric_threshold": 0.05, '
                                          '"radius_nb": 8, "radius_r": 0.1, "sor_k": 10, '
                                          '"sor_sigma": 1.0}')
