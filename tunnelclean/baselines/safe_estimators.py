"""Fitted scikit-learn estimators stored as data that cannot run code: a JSON document of the
object graph (class names, parameters, fitted attributes) beside an NPZ of its arrays, read with
``np.load(allow_pickle=False)``.

A pickle names any callable and calls it when loaded, so a model folder handed over by someone
else could run anything. Here the loader builds only the classes in :data:`ALLOWED` (those of the
stacked ensemble), fills them with JSON values and plain arrays, and checks the index arrays
that scikit-learn's compiled code follows (tree children, support-vector counts) so a crafted file
is refused instead of reading outside an array. A k-d tree is rebuilt from its points rather
than loaded, for the same reason.
"""
from __future__ import annotations

import base64
import copyreg
import importlib
import json
import math
from pathlib import Path

import numpy as np

__all__ = ["save_estimator", "load_estimator", "ALLOWED", "FORMAT", "UnsafeModelError"]

#: the ``format`` key of the JSON document
FORMAT = "tunnelclean-estimator/1"

#: Classes the loader may create (``cls.__new__`` then its state) or call with stored arguments.
#: Nothing outside this list is imported or called, whatever the file names.
ALLOWED = frozenset({
    "sklearn.ensemble._stacking:StackingClassifier",
    "sklearn.ensemble._bagging:BaggingClassifier",
    "sklearn.ensemble._forest:ExtraTreesClassifier",
    "sklearn.ensemble._forest:RandomForestClassifier",
    "sklearn.ensemble._hist_gradient_boosting.gradient_boosting:HistGradientBoostingClassifier",
    "sklearn.ensemble._hist_gradient_boosting.binning:_BinMapper",
    "sklearn.ensemble._hist_gradient_boosting.predictor:TreePredictor",
    "sklearn._loss.loss:HalfMultinomialLoss",
    "sklearn._loss.loss:HalfBinomialLoss",
    "sklearn._loss.link:MultinomialLogit",
    "sklearn._loss.link:LogitLink",
    "sklearn._loss.link:Interval",
    "sklearn.linear_model._logistic:LogisticRegression",
    "sklearn.neighbors._classification:KNeighborsClassifier",
    "sklearn.pipeline:Pipeline",
    "sklearn.preprocessing._data:StandardScaler",
    "sklearn.preprocessing._label:LabelEncoder",
    "sklearn.svm._classes:SVC",
    "sklearn.tree._classes:DecisionTreeClassifier",
    "sklearn.tree._classes:ExtraTreeClassifier",
    "sklearn.utils._bunch:Bunch",
    # compiled classes rebuilt by calling them (their own pickle constructors)
    "sklearn.tree._tree:Tree",
    "sklearn._loss._loss:CyHalfMultinomialLoss",
    "sklearn._loss._loss:CyHalfBinomialLoss",
    "sklearn._loss._loss:__pyx_unpickle_CyHalfMultinomialLoss",
    "sklearn._loss._loss:__pyx_unpickle_CyHalfBinomialLoss",
})


class UnsafeModelError(ValueError):
    """The document names a class outside :data:`ALLOWED`, or holds something malformed."""


def _name(obj) -> str:
    return f"{obj.__module__}:{obj.__qualname__}"


def _resolve(name: str):
    if name not in ALLOWED:
        raise UnsafeModelError(f"names {name!r}, which is not an allowed scikit-learn class")
    module, _, qual = name.partition(":")
    return getattr(importlib.import_module(module), qual)


# --- writing ---------------------------------------------------------------------------------

class _Encoder:
    def __init__(self):
        self.arrays: dict[str, np.ndarray] = {}
        self._array_key: dict[int, str] = {}
        self._memo: dict[int, int] = {}
        self._alive: list = []           # keeps encoded objects alive, so ids stay unique

    def array(self, a: np.ndarray) -> dict:
        if a.dtype.hasobject:
            raise UnsafeModelError(f"an object array ({a.dtype}) cannot be stored without pickle")
        key = self._array_key.get(id(a))
        if key is None:
            key = f"a{len(self.arrays)}"
            self.arrays[key] = a
            self._array_key[id(a)] = key
            self._alive.append(a)
        return {"$array": key}

    def __call__(self, o):
        if o is None or isinstance(o, (bool, str)):
            return o
        if isinstance(o, int) and not isinstance(o, np.integer):
            return o
        if isinstance(o, float) and not isinstance(o, np.floating):
            return o if math.isfinite(o) else {"$float": repr(o)}
        if isinstance(o, np.ndarray):
            return self.array(o)
        if isinstance(o, np.generic):
            return {"$scalar": self.array(np.asarray(o))}
        if isinstance(o, np.dtype):
            return {"$dtype": self.array(np.zeros(0, dtype=o))}
        if isinstance(o, bytes):
            return {"$bytes": base64.b64encode(o).decode("ascii")}
        if type(o) is list:
            return [self(v) for v in o]
        if type(o) is tuple:
            return {"$tuple": [self(v) for v in o]}
        if type(o) is dict:
            return {"$dict": [[self(k), self(v)] for k, v in o.items()]}
        if isinstance(o, type):
            name = _name(o)
            _resolve(name)
            return {"$type": name}
        if isinstance(o, np.random.Generator):
            if type(o.bit_generator).__name__ != "PCG64":
                raise UnsafeModelError(f"a random generator on {type(o.bit_generator).__name__}")
            return {"$generator": self(o.bit_generator.state)}
        return self.obj(o)

    def obj(self, o) -> dict:
        if id(o) in self._memo:
            return {"$ref": self._memo[id(o)]}
        n = self._memo[id(o)] = len(self._memo)
        self._alive.append(o)
        if type(o).__name__ == "KDTree" and type(o).__module__.startswith("sklearn.neighbors"):
            st = o.__getstate__()
            if type(st[11]).__name__ != "EuclideanDistance64":
                raise UnsafeModelError(f"a k-d tree with metric {type(st[11]).__name__}")
            return {"$id": n, "$kdtree": {"data": self.array(np.asarray(st[0])), "leaf_size": int(st[4])}}
        name = _name(type(o))
        if name not in ALLOWED:
            raise UnsafeModelError(f"{name} is not among the classes the safe format stores "
                                   "(tunnelclean.baselines.safe_estimators.ALLOWED)")
        red = o.__reduce_ex__(4)
        func, args = red[0], red[1]
        state = red[2] if len(red) > 2 else None
        listitems = list(red[3]) if len(red) > 3 and red[3] is not None else None
        dictitems = list(red[4]) if len(red) > 4 and red[4] is not None else None
        self._alive.append(red)
        out: dict = {"$id": n}
        if func is copyreg.__newobj__:
            if args[0] is not type(o):
                raise UnsafeModelError(f"{name} reduces to another class")
            out["$new"] = name
            out["args"] = self(tuple(args[1:]))
        else:
            fname = _name(func)
            _resolve(fname)
            out["$call"] = fname
            out["args"] = self(tuple(args))
        if state is not None:
            out["state"] = self(state)
        if listitems:
            out["items"] = self(listitems)
        if dictitems:
            out["dictitems"] = self([tuple(kv) for kv in dictitems])
        return out


def save_estimator(estimator, json_path: Path, npz_path: Path) -> None:
    """Write ``estimator`` as JSON (``json_path``) + NPZ (``npz_path``); raises
    :class:`UnsafeModelError` for a class the format does not store."""
    import sklearn

    enc = _Encoder()
    root = enc(estimator)
    doc = {"format": FORMAT, "sklearn_version": sklearn.__version__,
           "numpy_version": np.__version__, "root": root}
    Path(json_path).write_text(json.dumps(doc, allow_nan=False, separators=(",", ":")))
    with open(npz_path, "wb") as f:
        np.savez_compressed(f, **enc.arrays)


# --- reading ---------------------------------------------------------------------------------

class _Decoder:
    def __init__(self, arrays):
        self.arrays = arrays
        self.memo: dict[int, object] = {}

    def array(self, key):
        if not isinstance(key, str) or key not in self.arrays:
            raise UnsafeModelError(f"refers to a missing array {key!r}")
        return self.arrays[key]

    def __call__(self, d):
        if d is None or isinstance(d, (bool, int, float, str)):
            return d
        if isinstance(d, list):
            return [self(v) for v in d]
        if not isinstance(d, dict) or not d:
            raise UnsafeModelError(f"holds an unexpected value of type {type(d).__name__}")
        if "$array" in d:
            return self.array(d["$array"])
        if "$scalar" in d:
            a = self(d["$scalar"])
            if a.ndim != 0:
                raise UnsafeModelError("a scalar is not 0-dimensional")
            return a[()]
        if "$dtype" in d:
            return self(d["$dtype"]).dtype
        if "$float" in d:
            if d["$float"] not in ("nan", "inf", "-inf"):
                raise UnsafeModelError(f"bad float {d['$float']!r}")
            return float(d["$float"])
        if "$bytes" in d:
            return base64.b64decode(d["$bytes"])
        if "$tuple" in d:
            return tuple(self(v) for v in d["$tuple"])
        if "$dict" in d:
            return {self(k): self(v) for k, v in d["$dict"]}
        if "$type" in d:
            return _resolve(d["$type"])
        if "$generator" in d:
            state = self(d["$generator"])
            if not isinstance(state, dict) or state.get("bit_generator") != "PCG64":
                raise UnsafeModelError("a random generator other than PCG64")
            g = np.random.Generator(np.random.PCG64())
            g.bit_generator.state = state
            return g
        if "$ref" in d:
            if d["$ref"] not in self.memo:
                raise UnsafeModelError("refers to an object not defined before")
            return self.memo[d["$ref"]]
        if "$kdtree" in d:
            from sklearn.neighbors import KDTree

            kd = d["$kdtree"]
            data = np.asarray(self(kd["data"]), dtype=np.float64)
            leaf = kd["leaf_size"]
            if data.ndim != 2 or not isinstance(leaf, int) or leaf < 1:
                raise UnsafeModelError("a malformed k-d tree")
            obj = KDTree(data, leaf_size=leaf, metric="euclidean")
            self.memo[d["$id"]] = obj
            return obj
        if "$new" in d:
            cls = _resolve(d["$new"])
            obj = cls.__new__(cls, *self(d.get("args", {"$tuple": []})))
        elif "$call" in d:
            func = _resolve(d["$call"])
            obj = func(*self(d.get("args", {"$tuple": []})))
        else:
            raise UnsafeModelError(f"an object without a class (keys {sorted(d)[:4]})")
        self.memo[d["$id"]] = obj
        if "state" in d:
            _set_state(obj, self(d["state"]))
        for v in self(d.get("items", [])):
            obj.append(v)
        for k, v in self(d.get("dictitems", [])):
            obj[k] = v
        _check(obj)
        return obj


def _set_state(obj, state) -> None:
    """pickle's BUILD step: ``__setstate__`` or the instance dict (and slots)."""
    setstate = getattr(obj, "__setstate__", None)
    if setstate is not None:
        setstate(state)
        return
    slots = None
    if isinstance(state, tuple) and len(state) == 2:
        state, slots = state
    if state:
        if not isinstance(state, dict):
            raise UnsafeModelError(f"{type(obj).__name__}: state is not a mapping")
        obj.__dict__.update(state)
    for k, v in (slots or {}).items():
        setattr(obj, k, v)


def _bounded(idx, n, what, allow=()) -> None:
    idx = np.asarray(idx)
    ok = ((idx >= 0) & (idx < n)) | np.isin(idx, allow)
    if not ok.all():
        raise UnsafeModelError(f"{what} points outside its table ({int(idx[~ok][0])} of {n})")


def _check(obj) -> None:
    """Bounds of the index arrays compiled code follows without checking."""
    kind = type(obj).__name__
    if kind == "Tree":
        nodes = obj.__getstate__()["nodes"]
        n, leaf = len(nodes), nodes["left_child"] == -1
        _bounded(nodes["left_child"], n, "a tree's left child", (-1,))
        _bounded(nodes["right_child"], n, "a tree's right child", (-1,))
        if (leaf != (nodes["right_child"] == -1)).any() or \
                (nodes["left_child"][~leaf] <= np.flatnonzero(~leaf)).any():
            raise UnsafeModelError("a tree's children do not follow their parent")
        _bounded(nodes["feature"][~leaf], obj.n_features, "a tree's split feature")
    elif kind == "TreePredictor":
        nodes, n = obj.nodes, len(obj.nodes)
        inner = nodes["is_leaf"] == 0
        for side in ("left", "right"):
            _bounded(nodes[side][inner], n, f"a boosted tree's {side} child")
            if (nodes[side][inner] <= np.flatnonzero(inner)).any():
                raise UnsafeModelError("a boosted tree's children do not follow their parent")
        if (nodes["feature_idx"][inner] < 0).any():
            raise UnsafeModelError("a boosted tree splits on a negative feature")
        cat = inner & (nodes["is_categorical"] != 0)
        _bounded(nodes["bitset_idx"][cat], len(obj.raw_left_cat_bitsets), "a category bitset")
    elif kind in ("DecisionTreeClassifier", "ExtraTreeClassifier"):
        if hasattr(obj, "tree_") and obj.tree_.n_features != obj.n_features_in_:
            raise UnsafeModelError("a tree's feature count differs from its estimator's")
    elif kind == "HistGradientBoostingClassifier":
        for p in (p for row in getattr(obj, "_predictors", []) for p in row):
            inner = p.nodes["is_leaf"] == 0
            _bounded(p.nodes["feature_idx"][inner], obj.n_features_in_, "a boosted tree's feature")
    elif kind == "SVC" and hasattr(obj, "support_vectors_"):
        sv, ns = np.asarray(obj.support_vectors_), np.asarray(obj._n_support)
        if (ns < 0).any() or int(ns.sum()) != len(sv) or \
                np.asarray(obj._dual_coef_).shape != (len(ns) - 1, len(sv)) or \
                len(np.asarray(obj.support_)) != len(sv):
            raise UnsafeModelError("the support-vector counts do not match the support vectors")


def load_estimator(json_path: Path, npz_path: Path):
    """The estimator :func:`save_estimator` wrote; :class:`UnsafeModelError` when the document
    names a class outside :data:`ALLOWED` or is malformed (OSError / ValueError for unreadable
    files)."""
    try:
        doc = json.loads(Path(json_path).read_text())
    except RecursionError:
        raise UnsafeModelError("malformed (nested too deeply)") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT or "root" not in doc:
        raise UnsafeModelError(f"not a {FORMAT} document")
    with np.load(npz_path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    try:
        return _Decoder(arrays)(doc["root"])
    except UnsafeModelError:
        raise
    except Exception as exc:      # scikit-learn's own checks of the state it is given
        raise UnsafeModelError(f"malformed ({type(exc).__name__}: {str(exc)[:200]})") from None
