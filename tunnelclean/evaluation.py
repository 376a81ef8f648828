"""Evaluation of every method on labelled clouds: the method's Table 4 (approach, OA, mIoU) plus
per-class IoU, noise precision/recall, confusion matrices, wall time and peak memory, and the
side-by-side figures of truth against each method's labels."""
from __future__ import annotations

import contextlib
import json
import logging
import time
from pathlib import Path

import numpy as np
import pandas as pd

from tunnelclean.defaults import DEFAULT_MODEL
from tunnelclean.io import atomic_path, read
from tunnelclean.io.tables import write_table
from tunnelclean.labels import get_scheme, parse_labels
from tunnelclean.metrics import confusion, scores
from tunnelclean.processes import spawn_pool, stopped_on_error
from tunnelclean_schemas.denoise import DenoiseParams
from tunnelclean_schemas.evaluate import EvaluateParams
from tunnelclean_schemas.methods import parse_token
from tunnelclean_schemas.tables import EVALUATION, conform

__all__ = ["evaluate", "method_params", "table4_markdown", "run_one"]

log = logging.getLogger(__name__)

def _default(option: str):
    """The denoise parameters' default of ``option``."""
    return DenoiseParams.model_fields[option].default


def method_params(method: str, scheme: str, models: dict) -> dict:
    """DenoiseParams fields for a method token (``sor:10:1`` = SOR with K=10, sigma=1;
    ``randla@wuxi`` = RandLA-Net with the model ``wuxi``; plain ``randla`` = the default model):
    the options of its token (:data:`tunnelclean_schemas.methods.MethodEntry.token`), then its
    model, the scheme's unless its entry says the default model."""
    entry, args, model = parse_token(method)
    kw = {"method": entry.name}
    for option, text in zip(entry.token, args + [None] * len(entry.token)):
        d = _default(option)
        kw[option] = d if text is None else (type(d)(text) if d is not None else text)
    # point-transformer: the shipped <scheme>-pt; randla: the default model
    kw["model"] = model or models.get(entry.name, scheme if entry.scheme_model else DEFAULT_MODEL)
    for option, template in entry.scheme_options.items():
        kw[option] = models.get(entry.name, template.format(scheme=scheme))
    return kw


def label(method: str, models: dict | None = None) -> str:
    """A method token's name in the evaluation's tables."""
    entry, args, model = parse_token(method)
    model = model or (models or {}).get(method.partition("@")[0], "")
    if model:
        return f"{entry.title} (model {Path(model).name})"
    if not entry.scheme_model:
        return f"{entry.title} (default model {DEFAULT_MODEL})"
    if entry.label_template:
        shown = {o: args[i] if i < len(args) else f"{_default(o):g}"
                 for i, o in enumerate(entry.token)}
        return entry.label_template.format(**shown)
    return entry.title


def run_one(job: dict) -> dict:
    """Denoise one cloud with one method (in its own process when isolated)."""
    from tunnelclean.denoise import denoise

    t0 = time.perf_counter()
    s = denoise(DenoiseParams(input=job["cloud"], out=job["out"], overwrite=True, **job["kw"]))
    _stop_joblib_workers()
    return {"labelled": str(Path(job["out"]) / s["outputs"]["labelled"]),
            "wall_s": time.perf_counter() - t0, "peak_rss_mb": s["peak_rss_mb"],
            "scheme": s["scheme"]}


def _stop_joblib_workers() -> None:
    """Stop the worker processes joblib (loky) keeps after an estimator's parallel predict (the
    ensemble's): an isolated method's process waits for them at its exit, up to loky's idle
    timeout of 300 s, before the next method may start."""
    import sys

    mod = sys.modules.get("joblib.externals.loky.reusable_executor")
    executor = getattr(mod, "_executor", None) if mod is not None else None
    if executor is not None:
        executor.shutdown(wait=True, kill_workers=True)


def _warn_unlabelled(files, truths, labels: str) -> None:
    """Say how many points the scores leave out because ``--labels`` maps their values to no
    class (they are not scored, neither right nor wrong)."""
    for f, truth in zip(files, truths):
        n = int((truth < 0).sum())
        if n:
            log.warning("%s: %s of %s points have values that --labels %r maps to no class; "
                        "they are left out of the scores", Path(f).name, f"{n:,}",
                        f"{len(truth):,}", labels)


def _files(p: EvaluateParams) -> dict[str, list[Path]]:
    groups = {}
    for c in p.clouds:
        c = Path(c)
        if c.is_dir():
            files = sorted(c.glob("*.laz")) + sorted(c.glob("*.las"))
            groups[c.name] = files[: p.max_files]
        else:
            groups[c.stem] = [c]
    return groups


def evaluate(p: EvaluateParams, progress=None) -> dict:
    out = Path(p.out)
    scheme = get_scheme(p.scheme)
    to_idx = parse_labels(p.labels, scheme)       # a bad mapping refused before any folder
    out.mkdir(parents=True, exist_ok=True)
    rows, preds = [], {}
    groups = _files(p)
    pool = spawn_pool(1, max_tasks_per_child=1) if p.isolate else None
    with stopped_on_error(pool) if pool else contextlib.nullcontext():
        for gname, files in groups.items():
            truths = [to_idx(read(f).attributes["classification"]) for f in files]
            _warn_unlabelled(files, truths, p.labels)
            for m in p.methods:
                kw = method_params(m, p.scheme, p.models)
                cm = np.zeros((scheme.num_classes,) * 2, dtype=np.int64)
                cmb = np.zeros((2, 2), dtype=np.int64)
                wall, rss, n = 0.0, 0.0, 0
                for f, truth in zip(files, truths):
                    job = {"cloud": str(f), "out": str(out / "runs" / gname / m.replace(":", "_") / f.stem),
                           "kw": kw}
                    res = (pool.submit(run_one, job).result() if pool else run_one(job))
                    codes = read(res["labelled"]).attributes["classification"]
                    pred = scheme.codes_to_index(codes)
                    ok = truth >= 0
                    cm += confusion(truth[ok], pred[ok], scheme.num_classes)
                    keep = np.array([c in scheme.keep for c in scheme.classes])
                    cmb += confusion((~keep[truth[ok]]).astype(int), (~keep[pred[ok]]).astype(int), 2)
                    wall += res["wall_s"]
                    rss = max(rss, res["peak_rss_mb"])
                    n += int(ok.sum())
                    if len(files) == 1:
                        preds[(gname, m)] = pred
                sc = scores(cm, list(scheme.classes))
                bi = scores(cmb, ["kept", "removed"])
                removed = [c for c in scheme.classes if c not in scheme.keep][0]
                rows.append({"cloud": gname, "method": label(m, p.models), "scheme": scheme.name,
                             "oa": sc["oa"], "miou": sc["miou"], "iou": json.dumps(sc["iou"]),
                             "noise_precision": sc["precision"][removed],
                             "noise_recall": sc["recall"][removed], "confusion": json.dumps(cm.tolist()),
                             "wall_s": wall, "peak_rss_mb": rss, "points": n,
                             "oa_kept_removed": bi["oa"], "miou_kept_removed": bi["miou"]})
                if progress:
                    progress(rows[-1])
            if p.figures and len(files) == 1:
                _figures(files[0], truths[0], {label(m, p.models): preds[(gname, m)] for m in p.methods},
                         scheme, out / f"sidebyside_{gname}.png")
    df = pd.DataFrame(rows)
    write_table(conform(df, EVALUATION), out / "evaluation.parquet")
    with atomic_path(out / "evaluation.csv") as tmp:
        df.to_csv(tmp, index=False)
    with atomic_path(out / "table4.md") as tmp:
        tmp.write_text(table4_markdown(df))
    if p.figures:
        from tunnelclean.report.plots import plot_confusions

        for gname in groups:
            plot_confusions(df[df.cloud == gname], scheme, out / f"confusion_{gname}.png")
    return {"out": str(out), "rows": rows}


def table4_markdown(df: pd.DataFrame) -> str:
    """The method's Table 4 layout (approach, OA, mIoU) per cloud, with the extra columns."""
    lines = []
    for cloud, g in df.groupby("cloud", sort=False):
        lines.append(f"\n**{cloud}** ({g.points.iloc[0]:,} labelled points, {g.scheme.iloc[0]} scheme)\n")
        lines.append("| approach | OA (%) | mIoU (%) | IoU per class (%) | kept/removed mIoU (%) "
                     "| time (s) | peak memory (MB) |")
        lines.append("|---|---:|---:|---|---:|---:|---:|")
        for _, r in g.iterrows():
            iou = ", ".join(f"{k} {100 * v:.2f}" for k, v in json.loads(r.iou).items())
            lines.append(f"| {r.method} | {100 * r.oa:.2f} | {100 * r.miou:.2f} | {iou} | "
                         f"{100 * r.miou_kept_removed:.2f} | {r.wall_s:.1f} | {r.peak_rss_mb:.0f} |")
    return "\n".join(lines) + "\n"


def _figures(path: Path, truth: np.ndarray, preds: dict, scheme, png: Path) -> None:
    from tunnelclean.geometry.axis import axis_sample_step, fit_centreline
    from tunnelclean.report.plots import plot_side_by_side

    xyz = read(path).world
    cl = fit_centreline(xyz[:: axis_sample_step(len(xyz))])   # the sample denoise fits
    loc = cl.to_local(xyz)
    plot_side_by_side(loc, truth, preds, scheme, png)
