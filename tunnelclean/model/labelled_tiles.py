"""Loading labelled clouds as training / validation tiles: voxelise, find the axis, sort by chainage."""
from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from tunnelclean.labels import ClassScheme
from tunnelclean.errors import ConfigError, InputFileError, naming
from tunnelclean.geometry.axis import fit_axis
from tunnelclean.geometry.voxel import voxel_downsample
from tunnelclean.io import file_hash, read
from tunnelclean.model.patches import Tile, make_tile

__all__ = ["list_samples", "dataset_info", "sample_hashes", "check_separate", "load_tile", "load_tiles",
           "extra_features"]

log = logging.getLogger(__name__)


def list_samples(folders: list[Path]) -> list[Path]:
    files = []
    for f in folders:
        f = Path(f)
        if f.is_file():
            files.append(f)
            continue
        if not f.is_dir():
            raise InputFileError(f, "no such data folder")
        found = sorted(f.glob("*.laz")) + sorted(f.glob("*.las"))
        if not found:
            raise InputFileError(f, "holds no .laz/.las samples", "run tunnelclean synthesize first")
        files += found
    return files


def dataset_info(folders: list[Path], hashes: dict[str, str] | None = None) -> dict:
    """Scheme and content hash of data folders (from their manifests, else hashed here).
    ``hashes``, when given, receives every sample's content hash by path (what
    :func:`check_separate` compares), so no file is read twice."""
    out = {"folders": [], "scheme": None}
    hashes = {} if hashes is None else hashes
    for f in folders:
        f = Path(f)
        man = f / "manifest.json"
        if man.exists():
            m = json.loads(man.read_text())
            out["folders"].append({"path": str(f), "dataset_hash": m.get("dataset_hash"),
                                   "n": m.get("n"), "preset": m.get("preset"),
                                   "seed": m.get("seed")})
            hashes.update(_recorded_hashes(f, m))
            sch = m.get("config", {}).get("scheme")
        else:
            files = list_samples([f])
            known = {str(p): hashes.get(str(p)) or file_hash(p) for p in files}
            hashes.update(known)
            out["folders"].append({"path": str(f),
                                   "files": {p.name: known[str(p)] for p in files}})
            sch = None
        if sch:
            if out["scheme"] not in (None, sch):
                raise ConfigError(f"data folders mix class schemes {out['scheme']!r} and {sch!r}")
            out["scheme"] = sch
    return out


def _recorded_hashes(folder: Path, manifest: dict) -> dict[str, str]:
    """The sample hashes a generator manifest records, by sample path."""
    try:
        return {str(folder / Path(r["laz"]).name): r["sha256"] for r in manifest["samples"]}
    except (KeyError, TypeError):
        return {}


def sample_hashes(files: list[Path], known: dict[str, str] | None = None) -> list[str]:
    """Content hash of each sample file: from ``known`` (:func:`dataset_info`'s), else the one
    its folder's generator manifest records, else hashed here (a user's own labelled clouds)."""
    known = dict(known or {})
    out = []
    for p in map(Path, files):
        if str(p) not in known:
            try:
                known.update(_recorded_hashes(p.parent, json.loads(
                    (p.parent / "manifest.json").read_text())))
            except (OSError, ValueError):
                pass
        out.append(known.get(str(p)) or file_hash(p))
    return out


def check_separate(train_files: list[Path], val_files: list[Path],
                   known: dict[str, str] | None = None) -> dict:
    """Refuse validation samples that are training samples (the same file, or the same content
    under another name: two presets or folders generated with one seed can draw identical
    tunnels), and count the repeats within each set, which only weight those samples twice.
    ``known``: sample hashes already read (:func:`dataset_info`)."""
    if set(map(str, train_files)) & set(map(str, val_files)):
        raise ConfigError("training and validation share files; validation must be separate data")
    th, vh = sample_hashes(train_files, known), sample_hashes(val_files, known)
    by_hash = dict(zip(th, train_files))
    shared = [(v, by_hash[h]) for v, h in zip(val_files, vh) if h in by_hash]
    if shared:
        v, t = shared[0]
        raise ConfigError(f"{len(shared)} validation sample(s) are identical to training samples "
                          f"(e.g. {v} = {t}); validation must be separate data: generate it with "
                          "another seed")
    repeats = {"train": len(th) - len(set(th)), "val": len(vh) - len(set(vh))}
    for k, n in repeats.items():
        if n:
            log.warning("%d %s sample(s) repeat another one's content (folders generated with the "
                        "same seed by related presets?); they count twice", n, k)
    return repeats


def extra_features(cloud, features: list[str]) -> dict:
    ex = {}
    a = cloud.attributes
    if "rgb" in features:
        if not all(c in a for c in ("red", "green", "blue")):
            raise InputFileError(cloud.path, "the model needs colour (red, green, blue)")
        ex["rgb"] = np.stack([a["red"], a["green"], a["blue"]], 1).astype(np.float32)
    if "intensity" in features:
        if "intensity" not in a:
            raise InputFileError(cloud.path, "the model needs intensity")
        ex["intensity"] = np.asarray(a["intensity"], np.float32)
    return ex


def load_tile(path: Path, scheme: ClassScheme, voxel: float, features: list[str],
              labels_spec: str = "codes") -> Tile:
    from tunnelclean.labels import parse_labels

    cloud = read(path)
    cls = cloud.attributes.get("classification")
    if cls is None:
        raise InputFileError(path, "has no classification to train on")
    labels = parse_labels(labels_spec, scheme)(cls)
    if np.any(labels < 0):
        bad = sorted(set(np.asarray(cls)[labels < 0].tolist()))[:5]
        raise InputFileError(path, f"class codes {bad} are not in scheme {scheme.name!r}")
    g = voxel_downsample(cloud.xyz, voxel)
    xyz = cloud.xyz[g.index]
    with naming(path):
        cl = fit_axis(xyz)
    ex = {k: v[g.index] for k, v in extra_features(cloud, features).items()}
    return make_tile(cl.to_local(xyz), labels[g.index], ex)


def _load_one(args):
    path, scheme, voxel, features, labels_spec = args
    return load_tile(Path(path), scheme, voxel, features, labels_spec)


def load_tiles(files: list[Path], scheme: ClassScheme, voxel: float, features: list[str],
               workers: int = 1, labels_spec: str = "codes") -> list[Tile]:
    jobs = [(str(p), scheme, voxel, features, labels_spec) for p in files]
    if workers <= 1 or len(jobs) <= 1:
        return [_load_one(j) for j in jobs]
    from tunnelclean.processes import spawn_pool, stopped_on_error

    with stopped_on_error(spawn_pool(workers)) as ex:
        return list(ex.map(_load_one, jobs))
