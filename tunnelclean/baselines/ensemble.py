"""The method's stacked-ensemble baseline: per-point features (tunnel-frame coordinates without
chainage, and normals from the 10 nearest neighbours), base models KNN, gradient boosting, SVM,
extra trees, random forest and bagging tuned by grid search, a logistic-regression meta model
(scikit-learn stacking). Trained on the same synthetic tiles as the network.

The fitted model is a scikit-learn pickle (the only format scikit-learn offers); its SHA-256 is
recorded beside it and checked before loading, so a corrupt or swapped file is refused.
"""
from __future__ import annotations

import hashlib
import json
import logging
import time
from pathlib import Path

import numpy as np

from tunnelclean._version import code_version
from tunnelclean.errors import ModelFileError
from tunnelclean.io.common import atomic_path
from tunnelclean.labels import get_scheme

__all__ = ["features", "train_ensemble", "EnsembleMethod"]

log = logging.getLogger(__name__)
FILE = "ensemble.joblib"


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
    import joblib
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
    with atomic_path(out / FILE) as tmp:
        joblib.dump(stack, tmp, compress=3)
    record = {"name": out.name, "method": "ensemble", "scheme": sch.name, "voxel": voxel,
              "features": "x, z, radius, normal (10 NN), tunnel frame", "base_models": searched,
              "meta_model": "LogisticRegression", "n_train": int(len(X)), "n_search": int(len(Xs)),
              "seed": seed, "train_data": info, "val_data": dataset_info(val),
              "val_oa": va["oa"], "val_miou": va["miou"], "val_iou": va["iou"],
              "val_confusion": cm.tolist(), "sha256": hashlib.sha256((out / FILE).read_bytes()).hexdigest(),
              "wall_s": time.perf_counter() - t0, "code_version": code_version(),
              "trained_on": "synthetic data only"}
    with atomic_path(out / "record.json") as tmp:
        tmp.write_text(json.dumps(record, indent=1, default=str))
    return record


class EnsembleMethod:
    """The trained stack as a segmentation method: it reads tunnel-frame coordinates only (its
    normals come from them) at the voxel size it was trained at."""

    features = ("xyz",)

    def __init__(self, model_dir: Path):
        import joblib

        d = Path(model_dir)
        try:
            rec = json.loads((d / "record.json").read_text())
            blob = (d / FILE).read_bytes()
        except FileNotFoundError as exc:
            raise ModelFileError(d, f"ensemble model incomplete ({exc.filename} missing)",
                                 "train it with tunnelclean train-ensemble") from None
        if hashlib.sha256(blob).hexdigest() != rec.get("sha256"):
            raise ModelFileError(d / FILE, "checksum does not match its record: corrupt or replaced")
        import io

        self.model = joblib.load(io.BytesIO(blob))
        self.record = rec
        self.scheme = get_scheme(rec["scheme"])
        self.voxel = float(rec["voxel"])
        self.model_dir = d
        self.name = "stacked ensemble"

    def describe(self) -> dict:
        return {"method": "ensemble", "model_dir": str(self.model_dir), "scheme": self.scheme.name,
                "voxel": self.voxel, "val_miou": self.record.get("val_miou")}

    def predict(self, local, world, extra, seed=0) -> np.ndarray:
        f = features(local)
        p = np.zeros((len(f), self.scheme.num_classes), dtype=np.float32)
        for a in range(0, len(f), 200_000):
            p[a:a + 200_000] = self.model.predict_proba(f[a:a + 200_000])
        return p
