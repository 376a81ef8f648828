"""Files that must not run code or crash: ensemble models in a format that cannot execute (older
pickles refused unless trusted), torch weights read with ``weights_only``, damaged point files and
model records refused with the project's errors, a full disk reported in one line without debris,
and ``--copc`` refused before any output is written."""
from __future__ import annotations

import errno
import hashlib
import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from tunnelclean.errors import (ConfigError, CorruptFileError, InputFileError, ModelFileError,
                                OutputLocationError, UnsupportedFormatError)
from tunnelclean_cli import app

MODELS = Path(__file__).resolve().parents[1] / "data" / "models"


def _sha(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _serial(model):
    """The stack with every part on one thread: a forest's threads add their trees' votes in
    any order, which changes the last bit of a probability from one call to the next."""
    for est in (model, *model.estimators_, model.final_estimator_):
        if hasattr(est, "n_jobs"):
            est.n_jobs = 1
    return model


def _probe(n=5000, seed=4):
    from tunnelclean.baselines.ensemble import features

    rng = np.random.default_rng(seed)
    s, th = rng.uniform(0, 6, n), rng.uniform(-np.pi, np.pi, n)
    r = 2.7 + rng.normal(0, 0.01, n)
    r[: n // 10] = rng.uniform(0.3, 2.5, n // 10)
    return features(np.c_[s, r * np.cos(th), r * np.sin(th)])


# --- ensemble models: no pickle, no code ------------------------------------------------------

@pytest.fixture(scope="module")
def small_stack():
    """A stack of every kind of estimator the ensemble holds (scaled KNN and SVM, boosted trees,
    extra trees, a forest, bagging, a logistic meta model), fitted in a moment."""
    from sklearn.ensemble import (BaggingClassifier, ExtraTreesClassifier,
                                  HistGradientBoostingClassifier, RandomForestClassifier,
                                  StackingClassifier)
    from sklearn.linear_model import LogisticRegression
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    X = _probe(600, seed=1)
    y = (X[:, 2] < 2.6).astype(np.int64)                  # 0 lining, 1 other (scheme wuxi)
    base = [("knn", make_pipeline(StandardScaler(), KNeighborsClassifier(5))),
            ("gboost", HistGradientBoostingClassifier(max_iter=10, random_state=0)),
            ("svm", make_pipeline(StandardScaler(), SVC(random_state=0))),
            ("extra_trees", ExtraTreesClassifier(n_estimators=5, random_state=0, n_jobs=2)),
            ("random_forest", RandomForestClassifier(n_estimators=5, random_state=0, n_jobs=2)),
            ("bagging", BaggingClassifier(n_estimators=3, random_state=0, n_jobs=1))]
    return StackingClassifier(estimators=base, final_estimator=LogisticRegression(max_iter=1000),
                              cv=3).fit(X, y)


def _pickle_folder(tmp_path: Path, obj, name="legacy") -> Path:
    """An older-style ensemble folder: ``ensemble.joblib`` and a record holding its SHA-256."""
    import joblib

    d = tmp_path / name
    d.mkdir()
    joblib.dump(obj, d / "ensemble.joblib")
    rec = json.loads((MODELS / "ensemble-wuxi" / "record.json").read_text())
    for k in ("files_sha256", "format", "converted_from"):
        rec.pop(k, None)
    rec["sha256"] = _sha(d / "ensemble.joblib")
    (d / "record.json").write_text(json.dumps(rec))
    return d


class _WritesAFile:
    """Unpickling this writes a file: what a crafted model folder does."""

    def __init__(self, target):
        self.target = str(target)

    def __reduce__(self):
        return (exec, (f"open({self.target!r}, 'w').write('ran')",))


def test_a_crafted_pickle_folder_is_refused_without_running_it(tmp_path, tube_cloud):
    from tunnelclean.baselines.ensemble import EnsembleMethod
    from tunnelclean.io import write

    marker = tmp_path / "ran.txt"
    d = _pickle_folder(tmp_path, _WritesAFile(marker))
    with pytest.raises(ModelFileError, match=r"ensemble\.joblib.*pickle.*--trust-pickle"):
        EnsembleMethod(d)
    assert not marker.exists()
    # the command line: one line naming the file and what to do, exit 2, nothing written
    inp = write(tmp_path / "tube.laz", tube_cloud)
    r = CliRunner().invoke(app, ["denoise", str(inp), "--out", str(tmp_path / "out"),
                                 "--method", "ensemble", "--ensemble-model", str(d)])
    assert r.exit_code == 2, r.output
    assert "ensemble.joblib" in r.output and "--trust-pickle" in r.output
    assert "Traceback" not in r.output and not marker.exists()
    assert not any((tmp_path / "out").glob("*.laz"))
    # with --trust-pickle the user takes the risk: the file is loaded (and here, it runs; what
    # it gives back is no ensemble, which is refused)
    with pytest.raises(ModelFileError, match="does not predict"):
        EnsembleMethod(d, trust_pickle=True)
    assert marker.read_text() == "ran"


def test_a_trusted_pickle_converts_to_the_safe_format_with_identical_predictions(
        tmp_path, small_stack):
    from tunnelclean.baselines.ensemble import DOC, FILE, PICKLE, EnsembleMethod, convert_pickle

    d = _pickle_folder(tmp_path, small_stack)
    X = _probe()
    before = _serial(EnsembleMethod(d, trust_pickle=True).model).predict_proba(X)
    convert_pickle(d)
    assert not (d / PICKLE).exists() and (d / DOC).is_file() and (d / FILE).is_file()
    after_method = EnsembleMethod(d)                       # no trust needed any more
    after = _serial(after_method.model).predict_proba(X)
    assert np.array_equal(before, after)
    assert after_method.record["converted_from"]["sha256"] != after_method.record["files_sha256"]
    with np.load(d / FILE, allow_pickle=False) as z:       # plain arrays only
        assert not any(z[k].dtype.hasobject for k in z.files)


def test_the_shipped_ensembles_hold_no_pickle_and_predict_as_their_pickles_did():
    from tunnelclean.baselines.ensemble import EnsembleMethod, probe_labels_sha256

    folders = sorted(MODELS.glob("ensemble-*"))
    assert len(folders) >= 2
    for d in folders:
        assert not [p.name for p in d.iterdir() if p.suffix in (".joblib", ".pkl", ".pickle")]
        m = EnsembleMethod(d)
        # recorded from the pickle when the folder was converted
        assert probe_labels_sha256(m.model) == m.record["converted_from"]["probe_labels_sha256"]


def _tamper(d: Path, doc=None, arrays=None) -> None:
    """Rewrite a safe-format folder's JSON / NPZ and record their new SHA-256 (as an attacker
    handing over the whole folder would)."""
    from tunnelclean.baselines.ensemble import DOC, FILE

    if doc is not None:
        (d / DOC).write_text(json.dumps(doc))
    if arrays is not None:
        with open(d / FILE, "wb") as f:
            np.savez(f, **arrays)
    rec = json.loads((d / "record.json").read_text())
    rec["files_sha256"] = {DOC: _sha(d / DOC), FILE: _sha(d / FILE)}
    (d / "record.json").write_text(json.dumps(rec))


@pytest.mark.parametrize("callable_name", ["builtins:exec", "os:system", "posix:system",
                                           "subprocess:Popen", "numpy:load"])
def test_a_crafted_safe_format_folder_naming_another_callable_is_refused(tmp_path, callable_name):
    from tunnelclean.baselines.ensemble import EnsembleMethod

    marker = tmp_path / "ran.txt"
    d = tmp_path / "crafted"
    d.mkdir()
    shutil.copy(MODELS / "ensemble-wuxi" / "record.json", d)
    code = f"open({str(marker)!r}, 'w').write('ran')"
    doc = {"format": "tunnelclean-estimator/1",
           "root": {"$id": 0, "$call": callable_name, "args": {"$tuple": [code]}}}
    _tamper(d, doc=doc, arrays={})
    with pytest.raises(ModelFileError, match="not an allowed"):
        EnsembleMethod(d)
    assert not marker.exists()


def test_a_tree_whose_children_point_outside_its_nodes_is_refused(tmp_path):
    from sklearn.ensemble import RandomForestClassifier

    from tunnelclean.baselines.safe_estimators import (UnsafeModelError, load_estimator,
                                                       save_estimator)

    rng = np.random.default_rng(0)
    X, y = rng.normal(size=(200, 3)), rng.integers(0, 2, 200)
    forest = RandomForestClassifier(n_estimators=2, random_state=0).fit(X, y)
    save_estimator(forest, tmp_path / "f.json", tmp_path / "f.npz")
    assert np.array_equal(load_estimator(tmp_path / "f.json", tmp_path / "f.npz").predict_proba(X),
                          forest.predict_proba(X))
    with np.load(tmp_path / "f.npz") as z:
        arrays = {k: z[k] for k in z.files}
    key = next(k for k, a in arrays.items() if a.dtype.names and "left_child" in a.dtype.names)
    arrays[key]["left_child"][0] = 10 ** 9
    np.savez(tmp_path / "f.npz", **arrays)
    with pytest.raises(UnsafeModelError, match="outside"):
        load_estimator(tmp_path / "f.json", tmp_path / "f.npz")


def test_torch_checkpoints_are_loaded_weights_only(tmp_path, monkeypatch):
    """Every torch.load in the package passes weights_only=True, and the model loader does."""
    import re

    import torch

    from tunnelclean.model.store import load_model

    src = Path(__file__).resolve().parents[1] / "tunnelclean"
    calls = [(p, m.group(0)) for p in src.rglob("*.py")
             for m in re.finditer(r"torch\.load\([^)]*\)", p.read_text())]
    assert calls and all("weights_only=True" in c for _, c in calls), calls
    seen = []
    real = torch.load
    monkeypatch.setattr(torch, "load", lambda *a, **kw: (seen.append(kw), real(*a, **kw))[1])
    load_model("wuxi")
    assert seen and all(kw.get("weights_only") is True for kw in seen)


@pytest.mark.parametrize("voxel", [1e-9, float("nan"), -0.05, "big", None])
def test_a_model_record_with_an_unusable_voxel_size_is_refused(tmp_path, voxel):
    from tunnelclean.baselines.ensemble import EnsembleMethod
    from tunnelclean.model.store import load_model

    for name, load in (("wuxi", load_model), ("ensemble-wuxi", EnsembleMethod)):
        d = tmp_path / name
        d.mkdir()
        rec = json.loads((MODELS / name / "record.json").read_text())
        rec["voxel"] = voxel
        (d / "record.json").write_text(json.dumps(rec))
        with pytest.raises(ModelFileError, match=r"record\.json.*voxel"):
            load(d)


# --- damaged point files ------------------------------------------------------------------------

def _las(path: Path, n=1000) -> Path:
    import laspy

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.scales, header.offsets = [0.001] * 3, [512000.0, 5402000.0, 200.0]
    las = laspy.LasData(header)
    t = np.linspace(0, 2 * np.pi, n)
    las.x, las.y, las.z = 512000 + np.linspace(0, 8, n), 5402000 + 3 * np.cos(t), 200 + 3 * np.sin(t)
    las.write(path)
    return path


def test_a_las_holding_fewer_points_than_its_header_says_is_refused(tmp_path):
    from tunnelclean.io import iter_chunks, read

    full = _las(tmp_path / "full.las", n=1000)
    cut = tmp_path / "cut.las"
    data = full.read_bytes()
    cut.write_bytes(data[:len(data) - 400 * 30])         # 400 records of 30 bytes gone
    for load in (lambda: read(cut), lambda: list(iter_chunks(cut, chunk_size=300))):
        with pytest.raises(CorruptFileError, match=r"cut\.las.*1,000 points.*600") as exc:
            load()
        assert isinstance(exc.value, InputFileError)
    r = CliRunner().invoke(app, ["denoise", str(cut), "--out", str(tmp_path / "out"),
                                 "--method", "sor"])
    assert r.exit_code == 2 and "truncated" in r.output and "Traceback" not in r.output
    assert not any((tmp_path / "out").glob("*.la[sz]"))
    assert len(read(full)) == 1000                         # a whole file still reads


def _damaged(tmp_path: Path, kind: str) -> Path:
    xyz = np.c_[np.linspace(0, 8, 500), np.zeros(500), np.ones(500)]
    if kind == "las scale 1e300":
        p = _las(tmp_path / "s.las")
        b = bytearray(p.read_bytes())
        b[131:155] = struct.pack("<3d", 1e300, 1e300, 1e300)   # the header's x, y, z scales
        p.write_bytes(bytes(b))
        return p
    if kind == "npz nan origin":
        np.savez(tmp_path / "o.npz", xyz=xyz, origin=np.array([np.nan, 0, 0]))
        return tmp_path / "o.npz"
    if kind == "npz 0-d attribute":
        np.savez(tmp_path / "z.npz", xyz=xyz, intensity=np.array(7))
        return tmp_path / "z.npz"
    if kind == "npz far points":
        np.savez(tmp_path / "f.npz", xyz=xyz + [0, 0, 1e300])
        return tmp_path / "f.npz"
    import pyarrow as pa
    import pyarrow.parquet as pq

    origin = json.dumps([float("nan"), 0.0, 0.0]) if kind == "parquet nan origin" else "[1, 2"
    table = pa.table({"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]})
    pq.write_table(table.replace_schema_metadata({"tunnelclean.origin": origin}),
                   tmp_path / "o.parquet")
    return tmp_path / "o.parquet"


@pytest.mark.parametrize("kind,problem", [
    ("las scale 1e300", "scale factors"), ("npz nan origin", "origin"),
    ("npz 0-d attribute", "one value per point"), ("npz far points", "from the coordinate origin"),
    ("parquet nan origin", "origin"), ("parquet bad origin", "origin")])
def test_a_damaged_point_file_gives_an_error_naming_it_and_the_problem(tmp_path, kind, problem):
    from tunnelclean.io import iter_chunks, read

    path = _damaged(tmp_path, kind)
    for load in (lambda: read(path), lambda: read(path, dtype=np.float32),
                 lambda: list(iter_chunks(path, chunk_size=200, dtype=np.float32))):
        with pytest.raises(InputFileError, match=problem) as exc:
            load()
        assert str(path) in str(exc.value)


# --- a disk that fills during a write -----------------------------------------------------------

def test_a_full_disk_during_a_write_gives_one_clear_error_and_no_debris(tmp_path, monkeypatch,
                                                                        tube_cloud):
    import laspy

    from tunnelclean.io import atomic_path, write

    target = tmp_path / "w" / "cloud.npz"
    with pytest.raises(OutputLocationError, match=r"cloud\.npz: no space left"):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert not list(target.parent.iterdir())
    # a library that wraps the system's message (lazrs does) is understood too
    def full(self, *a, **kw):
        raise RuntimeError("IoError: No space left on device (os error 28)")

    monkeypatch.setattr(laspy.LasData, "write", full)
    with pytest.raises(OutputLocationError, match=r"cloud\.laz: no space left"):
        write(tmp_path / "w" / "cloud.laz", tube_cloud)
    assert not list(target.parent.iterdir())
    # other errors pass through unchanged
    with pytest.raises(ValueError, match="something else"):
        with atomic_path(target):
            raise ValueError("something else")


@pytest.mark.parametrize("stream", ["no", "yes"])
def test_a_disk_that_fills_during_a_denoise_run_gives_one_line_and_no_debris(
        tmp_path, monkeypatch, tube_cloud, stream):
    import laspy.laswriter

    from tunnelclean.io import write

    inp = write(tmp_path / "tube.laz", tube_cloud)

    def full(self, *a, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(laspy.laswriter.LasWriter, "write_points", full)
    monkeypatch.setattr(laspy.LasData, "write", full)
    out = tmp_path / "out"
    r = CliRunner().invoke(app, ["denoise", str(inp), "--out", str(out), "--method", "sor",
                                 "--stream", stream, "--chunk-size", "10000"])
    assert r.exit_code == 2, r.output
    assert "no space left" in r.output and "Traceback" not in r.output
    leftovers = [p for p in tmp_path.rglob("*") if p.is_file() and p != inp]
    assert not leftovers, leftovers


# --- --copc, checked before any output ----------------------------------------------------------

def test_copc_without_copclib_or_with_a_non_las_input_is_refused_before_any_output(
        tmp_path, tube_cloud, monkeypatch):
    import sys

    from tunnelclean.io import write
    from tunnelclean.io.copc import check_copc

    laz = write(tmp_path / "tube.laz", tube_cloud)
    npz = write(tmp_path / "tube.npz", tube_cloud)
    monkeypatch.setitem(sys.modules, "copclib", None)      # import copclib -> ImportError
    with pytest.raises(ConfigError, match="copclib"):
        check_copc(laz)
    out = tmp_path / "a"
    r = CliRunner().invoke(app, ["denoise", str(laz), "--out", str(out), "--method", "sor", "--copc"])
    assert r.exit_code == 2 and "copclib" in r.output and "Traceback" not in r.output
    assert not out.exists() or not any(out.iterdir())
    monkeypatch.setitem(sys.modules, "copclib", type(sys)("copclib"))   # "installed"
    out = tmp_path / "b"
    r = CliRunner().invoke(app, ["denoise", str(npz), "--out", str(out), "--method", "sor", "--copc"])
    assert r.exit_code == 2 and "LAS/LAZ" in r.output and str(npz) in r.output
    assert not out.exists() or not any(out.iterdir())
    with pytest.raises(UnsupportedFormatError):
        check_copc(npz)
    check_copc(laz)


def test_copc_names_every_dimension_it_leaves_out(tmp_path, caplog, tube_cloud):
    import laspy

    from tunnelclean.io import read, write
    from tunnelclean.io.copc import dropped_by_copc

    p = write(tmp_path / "t.laz", tube_cloud, classification=np.full(len(tube_cloud), 64, np.uint8),
              extra={"noise_prob": np.zeros(len(tube_cloud), np.float32),
                     "reflectance": np.ones(len(tube_cloud), np.float32)})
    las = read(p).las
    dropped = dropped_by_copc(las.header)
    assert dropped["extra dimensions"] == ["noise_prob", "reflectance"]
    assert any("Classification" in v for v in dropped["VLRs"])
    pytest.importorskip("copclib", reason="copclib (the [copc] extra) is not installed")
    from tunnelclean.io.copc import write_copc

    with caplog.at_level("WARNING", logger="tunnelclean.io.copc"):
        out = write_copc(tmp_path / "t.copc.laz", las)
    assert "noise_prob" in caplog.text and "reflectance" in caplog.text
    with laspy.CopcReader.open(out) as reader:
        assert reader.header.point_count == len(tube_cloud)


def test_salvage_writes_the_points_a_truncated_las_holds_and_what_was_lost(tmp_path):
    from tunnelclean.io import read

    full = _las(tmp_path / "full.las", n=3000)
    cut = tmp_path / "cut.las"
    data = full.read_bytes()
    # cut inside a record, as a copy that stops at any byte is: 1,000 records of 30 bytes and
    # 7 bytes of the one before gone; that one is lost, every whole record before it is kept
    cut.write_bytes(data[:len(data) - 1000 * 30 - 7])
    before = cut.read_bytes()
    out = tmp_path / "saved" / "cut.salvaged.las"
    r = CliRunner().invoke(app, ["salvage", str(cut), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "1,999 of 3,000 points" in r.output and "1,001 lost" in r.output
    saved, whole = read(out), read(full)
    assert len(saved) == 1999 and saved.las.header.point_count == 1999
    assert np.array_equal(saved.xyz, whole.xyz[:1999])                  # as measured, in order
    assert np.allclose(saved.las.header.maxs, whole.xyz[:1999].max(0), atol=1e-3)
    rec = json.loads((out.parent / "cut.salvaged.las.salvage.json").read_text())
    assert (rec["claimed"], rec["held"], rec["lost"]) == (3000, 1999, 1001)
    assert rec["source_sha256"] == "sha256:" + hashlib.sha256(before).hexdigest()
    assert cut.read_bytes() == before                                  # the damaged file is kept
    # the salvaged file runs; the truncated one is still refused, and says how to go on
    r = CliRunner().invoke(app, ["denoise", str(out), "--out", str(tmp_path / "o"),
                                 "--method", "sor"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["denoise", str(cut), "--out", str(tmp_path / "o2"),
                                 "--method", "sor"])
    assert r.exit_code == 2 and "tunnelclean salvage" in r.output
    # a second salvage does not overwrite unless told; the input is never the output; a whole
    # file gets no copy
    again = CliRunner().invoke(app, ["salvage", str(cut), "--out", str(out)])
    assert again.exit_code == 2 and "--overwrite" in again.output
    onto = CliRunner().invoke(app, ["salvage", str(cut), "--out", str(cut)])
    assert onto.exit_code == 2 and cut.read_bytes() == before
    ok = CliRunner().invoke(app, ["salvage", str(full), "--out", str(tmp_path / "w.las")])
    assert ok.exit_code == 0 and "whole" in ok.output and not (tmp_path / "w.las").exists()


def test_salvage_does_not_copy_the_extended_vlrs_the_cut_took_with_it(tmp_path):
    import laspy

    from tunnelclean.io.las import salvage_las

    las = laspy.read(_las(tmp_path / "full.las", n=3000))
    from laspy.vlrs.vlrlist import VLRList

    las.evlrs = VLRList([laspy.VLR("survey", 7, "after the points", b"y" * 400)])
    las.write(tmp_path / "full.las")
    data = (tmp_path / "full.las").read_bytes()
    (tmp_path / "cut.las").write_bytes(data[:len(data) - 800 * 30])   # the EVLR and ~785 records
    start = laspy.open(tmp_path / "full.las").header.offset_to_point_data
    held = (len(data) - 800 * 30 - start) // 30
    rec = salvage_las(tmp_path / "cut.las", tmp_path / "s.las")
    assert rec["evlrs_lost"] == 1 and rec["held"] == held and 2000 < held < 2300
    out = laspy.read(tmp_path / "s.las")
    assert len(out.points) == held and not out.evlrs            # no empty record made up


def test_salvage_of_a_laz_cut_short_says_why_it_cannot(tmp_path):
    full = _las(tmp_path / "full.laz", n=3000)
    cut = tmp_path / "cut.laz"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.6)])
    r = CliRunner().invoke(app, ["salvage", str(cut), "--out", str(tmp_path / "s.laz")])
    assert r.exit_code == 2 and "cut.laz" in r.output and "chunk table" in r.output
    assert "Traceback" not in r.output and not (tmp_path / "s.laz").exists()


def test_records_are_json_every_reader_parses():
    """run.json and summary.json hold "no value" as null: Python writes NaN and Infinity by
    default, which JSON (a browser's JSON.parse, jq 1.6) refuses."""
    from tunnelclean.io.common import strict_json

    text = strict_json({"d": float("nan"), "r": [float("inf"), 1.5, np.float32(2.0)],
                        "n": np.int64(3), "ok": np.bool_(True), "p": Path("a/b")})
    back = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} written"))
    assert back == {"d": None, "r": [None, 1.5, 2.0], "n": 3, "ok": True, "p": "a/b"}
