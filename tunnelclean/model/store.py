"""Saving and loading models: weights as a plain state_dict (``torch.load(weights_only=True)``,
never an arbitrary pickle) next to a JSON record of how they were made, which holds the weights'
SHA-256: a damaged or replaced weights file is refused before it is loaded."""
from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import torch

from tunnelclean.errors import ModelFileError
from tunnelclean.io.common import atomic_path
from tunnelclean.labels import get_scheme
from tunnelclean_data import DATA_DIR
from tunnelclean_schemas.model import network_config

__all__ = ["save_model", "load_model", "build_network", "resolve_model_dir", "MODELS_DIR",
           "read_record", "read_json_record", "record_voxel", "write_record", "weights_sha256",
           "WEIGHTS_SHA256"]

log = logging.getLogger(__name__)

MODELS_DIR = DATA_DIR / "models"
WEIGHTS = "model.pt"
RECORD = "record.json"
#: record.json key of the weights file's SHA-256 (hex)
WEIGHTS_SHA256 = "weights_sha256"


def weights_sha256(path: Path) -> str:
    """SHA-256 (hex) of a weights file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 22):
            h.update(block)
    return h.hexdigest()


def save_model(out: Path, model: torch.nn.Module, record: dict) -> None:
    """Write ``model.pt`` and ``record.json`` (with the weights' SHA-256) into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / WEIGHTS) as tmp:
        torch.save({k: v.detach().cpu() for k, v in model.state_dict().items()}, tmp)
        digest = weights_sha256(tmp)
    write_record(out, {**record, WEIGHTS_SHA256: digest})


def write_record(out: Path, record: dict) -> None:
    """Write ``record.json``; a record without the weights' hash keeps the one already recorded
    for the weights in ``out`` (training's final record is built from its starting record)."""
    out = Path(out)
    if WEIGHTS_SHA256 not in record:
        try:
            prev = json.loads((out / RECORD).read_text()).get(WEIGHTS_SHA256)
        except (FileNotFoundError, ValueError, AttributeError):
            prev = None
        if prev:
            record = {**record, WEIGHTS_SHA256: prev}
    with atomic_path(out / RECORD) as tmp:
        tmp.write_text(json.dumps(record, indent=1, default=str))


def resolve_model_dir(name_or_path: str | Path) -> Path:
    """A shipped model by name (``dpt``, ``wuxi``) or a folder / weights file path."""
    p = Path(name_or_path)
    if p.suffix == ".pt":
        p = p.parent
    if not p.exists() and (MODELS_DIR / str(name_or_path)).exists():
        p = MODELS_DIR / str(name_or_path)
    if not p.is_dir():
        avail = sorted(d.name for d in MODELS_DIR.iterdir() if (d / RECORD).exists()) \
            if MODELS_DIR.is_dir() else []
        raise ModelFileError(p, "no such model", f"shipped models: {', '.join(avail) or 'none'}")
    return p


def read_json_record(model_dir: Path) -> dict:
    """A model folder's ``record.json`` as a dict; a missing or unreadable one is a
    :class:`ModelFileError` naming it."""
    path = Path(model_dir) / RECORD
    try:
        rec = json.loads(path.read_text())
    except FileNotFoundError:
        raise ModelFileError(path, "the model's training record is missing") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise ModelFileError(path, f"the training record is not valid JSON ({exc})") from exc
    except OSError as exc:
        raise ModelFileError(path, f"cannot read the training record ({exc.strerror or exc})") from None
    if not isinstance(rec, dict):
        raise ModelFileError(path, "the training record is not a JSON object")
    return rec


def record_voxel(path: Path, rec: dict) -> float:
    """The voxel size (m) a record says its model was trained at, refused (naming ``path``)
    outside the range a run accepts: a damaged 1e-9 would explode the voxel grid."""
    from tunnelclean_schemas.common import VOXEL_RANGE

    lo, hi = VOXEL_RANGE
    v = rec.get("voxel")
    try:
        ok = not isinstance(v, bool) and lo <= float(v) <= hi      # NaN fails too
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ModelFileError(path, f"the training record's voxel size {v!r} is outside {lo:g} to "
                             f"{hi:g} m", "the record is damaged: re-install or retrain the model")
    return float(v)


def read_record(model_dir: Path) -> dict:
    path = Path(model_dir) / RECORD
    rec = read_json_record(model_dir)
    for key in ("model", "scheme", "voxel"):
        if key not in rec:
            raise ModelFileError(path, f"the training record lacks {key!r}")
    record_voxel(path, rec)
    return rec


def load_model(name_or_path, device: str | torch.device = "cpu", scheme: str | None = None):
    """``(model in eval mode, record)``: RandLA-Net, or the unrolled network where the record's
    ``model`` says ``"network": "unrolled"``; checks weights against the recorded configuration
    and, when ``scheme`` is given, that the model was trained for that class scheme."""
    d = resolve_model_dir(name_or_path)
    rec = read_record(d)
    if scheme is not None and rec["scheme"] != scheme:
        raise ModelFileError(d, f"trained for class scheme {rec['scheme']!r}, not {scheme!r}",
                             "choose a model of that scheme")
    try:
        cfg = network_config(rec["model"])
    except Exception as exc:
        raise ModelFileError(d / RECORD, f"invalid model configuration ({exc})") from exc
    if cfg.num_classes != get_scheme(rec["scheme"]).num_classes:
        raise ModelFileError(d / RECORD, "class count does not match the class scheme")
    path = d / WEIGHTS
    try:
        _check_weights(path, rec)
        state = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ModelFileError(path, "the weights file is missing") from None
    except ModelFileError:
        raise
    except Exception as exc:
        raise ModelFileError(path, f"cannot load weights ({type(exc).__name__}: {exc})",
                             "the file is corrupt or not a tunnelclean state_dict") from exc
    model = build_network(cfg)
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise ModelFileError(path, f"weights do not fit the recorded network ({exc})") from exc
    model.eval().to(device)
    return model, rec


def build_network(cfg) -> torch.nn.Module:
    """The untrained network of a configuration (:func:`network_config`'s)."""
    if getattr(cfg, "network", None) == "unrolled":
        from tunnelclean.model.unrolled import UnrolledNet

        return UnrolledNet(cfg)
    from tunnelclean.model.randlanet import RandLANet

    return RandLANet(cfg)


def _check_weights(path: Path, rec: dict) -> None:
    """Refuse weights whose SHA-256 is not the recorded one; a record from before hashes were
    recorded loads with a warning."""
    want = rec.get(WEIGHTS_SHA256)
    if not want:
        log.warning("%s: record.json has no %s (a model saved by an older tunnelclean): the weights "
                    "cannot be checked for damage; save the model again to record it",
                    path, WEIGHTS_SHA256)
        return
    if weights_sha256(path) != want:
        raise ModelFileError(path, "weights do not match the SHA-256 in record.json",
                             "the file is damaged or was replaced; re-install the shipped model "
                             "or train it again")
