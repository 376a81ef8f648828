"""The method's stacked-ensemble baseline: per-point features (tunnel-frame coordinates without
chainage, and normals from the 10 nearest neighbours), base models KNN, gradient boosting, SVM,
extra trees, random forest and bagging tuned by grid search, a logistic-regression meta model
(scikit-learn stacking). Trained on the same synthetic tiles as the network.

The fitted model is stored as JSON + NPZ (:mod:`tunnelclean.baselines.safe_estimators`), a
format that cannot run code when loaded; the files' SHA-256 are recorded beside them and checked,
so a corrupt or swapped file is refused. A folder from before holds a joblib pickle, which runs
whatever it contains: it is refused unless the caller trusts it (``--trust-pickle``), and
:func:`convert_pickle` turns it into the safe format once.
"""
from __future__ import annotations

import hashlib
import json
import logging
import time
from pathlib import Path

import numpy as np

from tunnelclean._version import code_version
from tunnelclean.baselines.safe_estimators import FORMAT
from tunnelclean.errors import ConfigError, ModelFileError
from tunnelclean.io.common import atomic_path
from tunnelclean.labels import get_scheme

__all__ = ["features", "train_ensemble", "EnsembleMethod", "convert_pickle", "is_ensemble_dir",
           "FILE", "DOC", "PICKLE"]

log = logging.getLogger(__name__)
#: the estimators' arrays (NPZ, no pickled objects) and their object graph (JSON)
FILE, DOC = "ensemble.npz", "ensemble.json"
#: the pickle of folders written before the safe format
PICKLE = "ensemble.joblib"
#: record.json key: SHA-256 (hex) of each model file
FILES_SHA256 = "files_sha256"
TRUST_HINT = ("pass --trust-pickle only if you trust whoever made this folder, or retrain it "
              "with tunnelclean train-ensemble, which writes the safe JSON + NPZ format")


def is_ensemble_dir(path: Path) -> bool:
    """Whether ``path`` is an ensemble model folder (safe format or an older pickle)."""
    p = Path(path)
    return (p / FILE).is_file() or (p / PICKLE).is_file()


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _save(out: Path, estimator) -> dict:
    """Write the safe-format files of ``estimator`` into ``out``; their SHA-256 by name."""
    from tunnelclean.baselines.safe_estimators import save_estimator

    with atomic_path(out / DOC) as doc, atomic_path(out / FILE) as npz:
        save_estimator(estimator, doc, npz)
        digests = {DOC: _sha256(doc), FILE: _sha256(npz)}
    return digests


def convert_pickle(model_dir: Path) -> Path:
    """Rewrite an older ensemble folder's pickle (``ensemble.joblib``) in the safe format and
    remove the pickle. Loading the pickle runs its code: call this only on a folder you trust.
    Predictions are unchanged (the same estimators, the same arrays)."""
    from tunnelclean.model.store import read_json_record

    d = Path(model_dir)
    rec = read_json_record(d)
    blob = (d / PICKLE).read_bytes()
    model = EnsembleMethod._load_pickle(d, rec, blob)
    digests = _save(d, model)
    rec = {k: v for k, v in rec.items() if k != "sha256"}
    rec.update({"format": FORMAT, FILES_SHA256: digests,
                "converted_from": {"file": PICKLE, "sha256": hashlib.sha256(blob).hexdigest(),
                                   "probe_labels_sha256": probe_labels_sha256(model)}})
    with atomic_path(d / "record.json") as tmp:
        tmp.write_text(json.dumps(rec, indent=1, default=str))
    (d / PICKLE).unlink()
    return d


def probe_labels_sha256(estimator, n: int = 4000) -> str:
    """SHA-256 of the classes ``estimator`` predicts for ``n`` fixed feature rows (seed 0): the
    conversion records it, so a check can show the converted model predicts as the pickle did."""
    rng = np.random.default_rng(0)
    xz = rng.uniform(-4, 4, size=(n, 2))
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    f = np.column_stack([xz, np.hypot(xz[:, 0], xz[:, 1]), nrm]).astype(np.float32)
    from joblib import parallel_config

    with parallel_config(backend="sequential"):     # no worker processes for a small probe
        labels = estimator.predict(f)
    return hashlib.sha256(np.asarray(labels, dtype=np.int64).tobytes()).hexdigest()


def features(local: np.ndarray, k: int = 10) -> np.ndarray:
    """(x, z, radius, n_s, n_x, n_z): cross-section coordinates and unit normals (oriented to the
    axis) from the ``k`` nearest neighbours."""
    from scipy.spatial import cKDTree

    loc = np.asarray(local, dtype=np.float64)
    _, idx = cKDTree(loc).query(loc, k=min(k, len(loc)))
    nb = loc[idx] - loc[idx].mean(axis=1, keepdims=True)
    n = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))[1][:, :, 0]
    flip = (n[:, 1] * -loc[:, 1] + n[:, 2] * -loc[:, 2]) < 0
    n[flip] *= -1
    r = np.hypot(loc[:, 1], loc[:, 2])
    return np.column_stack([loc[:, 1], loc[:, 2], r, n]).astype(np.float32)


def _sample(tiles, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    per = max(1, n // len(tiles))
    X, y = [], []
    for t in tiles:
        f = features(t.local)
        pick = rng.choice(len(t), size=min(per, len(t)), replace=False)
        X.append(f[pick])
        y.append(t.labels[pick])
    return np.concatenate(X), np.concatenate(y)


def train_ensemble(data: list[Path], val: list[Path], out: Path, scheme: str | None = None,
                   voxel: float | None = None, n_train: int = 20_000, n_search: int = 6_000,
                   seed: int = 0) -> dict:
    """Grid-search each base model on a subsample, stack them, save model and record."""
    from sklearn.ensemble import (BaggingClassifier, ExtraTreesClassifier,
                                  HistGradientBoostingClassifier, RandomForestClassifier,
                                  StackingClassifier)
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import GridSearchCV
    from sklearn.neighbors import KNeighborsClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.svm import SVC

    from tunnelclean_schemas.train import DEFAULT_VOXEL
    from tunnelclean.metrics import confusion, scores
    from tunnelclean.model.labelled_tiles import dataset_info, list_samples, load_tiles

    t0 = time.perf_counter()
    info = dataset_info(data)
    sch = get_scheme(scheme or info["scheme"])
    voxel = voxel or DEFAULT_VOXEL[sch.name]
    tiles = load_tiles(list_samples(data), sch, voxel, ["xyz"], workers=2)
    vtiles = load_tiles(list_samples(val), sch, voxel, ["xyz"], workers=2)
    rng = np.random.default_rng(seed)
    X, y = _sample(tiles, n_train, rng)
    Xs, ys = X[:n_search], y[:n_search]
    grids = {
        "knn": (make_pipeline(StandardScaler(), KNeighborsClassifier()),
                {"kneighborsclassifier__n_neighbors": [5, 15, 31]}),
        "gboost": (HistGradientBoostingClassifier(random_state=seed),
                   {"max_depth": [None, 8], "learning_rate": [0.1, 0.2]}),
        "svm": (make_pipeline(StandardScaler(), SVC(random_state=seed)),
                {"svc__C": [1.0, 10.0], "svc__gamma": ["scale"]}),
        "extra_trees": (ExtraTreesClassifier(n_estimators=60, random_state=seed, n_jobs=2),
                        {"max_depth": [None, 20], "min_samples_leaf": [1, 3]}),
        "random_forest": (RandomForestClassifier(n_estimators=60, random_state=seed, n_jobs=2),
                          {"max_depth": [None, 20], "min_samples_leaf": [1, 3]}),
        "bagging": (BaggingClassifier(n_estimators=30, random_state=seed, n_jobs=2),
                    {"max_samples": [0.5, 1.0]}),
    }
    best, searched = [], {}
    for name, (est, grid) in grids.items():
        gs = GridSearchCV(est, grid, cv=3, scoring="f1_macro", n_jobs=1).fit(Xs, ys)
        best.append((name, gs.best_estimator_))
        searched[name] = {"best_params": gs.best_params_, "cv_f1_macro": float(gs.best_score_)}
        log.info("%s: %s (CV macro F1 %.4f)", name, gs.best_params_, gs.best_score_)
    stack = StackingClassifier(estimators=best, final_estimator=LogisticRegression(max_iter=1000),
                               cv=3, n_jobs=1).fit(X, y)
    cm = np.zeros((sch.num_classes,) * 2, dtype=np.int64)
    for t in vtiles:
        cm += confusion(t.labels, stack.predict(features(t.local)), sch.num_classes)
    va = scores(cm, list(sch.classes))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    digests = _save(out, stack)
    if (out / PICKLE).exists():           # an older pickle would describe another model
        (out / PICKLE).unlink()
    record = {"name": out.name, "method": "ensemble", "scheme": sch.name, "voxel": voxel,
              "features": "x, z, radius, normal (10 NN), tunnel frame", "base_models": searched,
              "meta_model": "LogisticRegression", "n_train": int(len(X)), "n_search": int(len(Xs)),
              "seed": seed, "train_data": info, "val_data": dataset_info(val),
              "val_oa": va["oa"], "val_miou": va["miou"], "val_iou": va["iou"],
              "val_confusion": cm.tolist(), "format": FORMAT, FILES_SHA256: digests,
              "wall_s": time.perf_counter() - t0, "code_version": code_version(),
              "trained_on": "synthetic data only"}
    with atomic_path(out / "record.json") as tmp:
        tmp.write_text(json.dumps(record, indent=1, default=str))
    return record


class EnsembleMethod:
    """The trained stack as a segmentation method: it reads tunnel-frame coordinates only (its
    normals come from them) at the voxel size it was trained at."""

    features = ("xyz",)

    def __init__(self, model_dir: Path, trust_pickle: bool = False):
        from tunnelclean.model.store import read_json_record, record_voxel

        d = Path(model_dir)
        rec = read_json_record(d)
        try:
            self.scheme = get_scheme(rec["scheme"])
        except (KeyError, TypeError, ValueError, ConfigError) as exc:
            raise ModelFileError(d / "record.json", f"no usable class scheme ({exc})") from None
        self.voxel = record_voxel(d / "record.json", rec)
        if (d / FILE).exists() or (d / DOC).exists():
            self.model = self._load_safe(d, rec)
        elif (d / PICKLE).exists():
            if not trust_pickle:
                raise ModelFileError(d / PICKLE, "a model pickle, refused: loading it would run "
                                     "whatever code it holds", TRUST_HINT)
            self.model = self._load_pickle(d, rec)
        else:
            raise ModelFileError(d, f"ensemble model incomplete ({FILE} and {DOC} missing)",
                                 "train it with tunnelclean train-ensemble")
        classes = getattr(self.model, "classes_", None)
        if not hasattr(self.model, "predict_proba") or classes is None or \
                not np.array_equal(classes, np.arange(self.scheme.num_classes)):
            raise ModelFileError(d, f"the ensemble does not predict the {self.scheme.num_classes} "
                                 f"classes of scheme {self.scheme.name!r}",
                                 "train it again with tunnelclean train-ensemble")
        self.record = rec
        self.model_dir = d
        self.name = "stacked ensemble"

    @staticmethod
    def _load_safe(d: Path, rec: dict):
        from tunnelclean.baselines.safe_estimators import UnsafeModelError, load_estimator

        want = rec.get(FILES_SHA256) or {}
        for name in (DOC, FILE):
            path = d / name
            if not path.is_file():
                raise ModelFileError(d, f"ensemble model incomplete ({name} missing)",
                                     "train it with tunnelclean train-ensemble")
            if not isinstance(want, dict) or _sha256(path) != want.get(name):
                raise ModelFileError(path, "checksum does not match its record: corrupt or replaced")
        try:
            return load_estimator(d / DOC, d / FILE)
        except UnsafeModelError as exc:
            raise ModelFileError(d / DOC, f"refused: {exc}",
                                 "only scikit-learn estimators of the stacked ensemble load") from None
        except (OSError, ValueError, EOFError) as exc:
            raise ModelFileError(d, f"cannot read the ensemble files ({type(exc).__name__}: {exc})",
                                 "the files are damaged; train it again") from None

    @staticmethod
    def _load_pickle(d: Path, rec: dict, blob: bytes | None = None):
        """The pickle's estimator, after its SHA-256 is checked against the record (this runs
        the pickle's code: only for a folder the user trusts)."""
        import io

        import joblib

        blob = (d / PICKLE).read_bytes() if blob is None else blob
        if hashlib.sha256(blob).hexdigest() != rec.get("sha256"):
            raise ModelFileError(d / PICKLE, "checksum does not match its record: corrupt or replaced")
        log.warning("%s: loading a pickle, trusted as asked; convert it once with "
                    "tunnelclean.baselines.ensemble.convert_pickle", d / PICKLE)
        return joblib.load(io.BytesIO(blob))

    def describe(self) -> dict:
        return {"method": "ensemble", "model_dir": str(self.model_dir), "scheme": self.scheme.name,
                "voxel": self.voxel, "val_miou": self.record.get("val_miou")}

    def predict(self, local, world, extra, seed=0) -> np.ndarray:
        f = features(local)
        p = np.zeros((len(f), self.scheme.num_classes), dtype=np.float32)
        for a in range(0, len(f), 200_000):
            p[a:a + 200_000] = self.model.predict_proba(f[a:a + 200_000])
        return p
