"""Probe of issue 25: the unrolled-grid network (benchmarks/unrolled_probe.py) against RandLA-Net
``tunnel`` on the same held-out synthetic clouds (and, as evaluation only, moshnet-1-1).

    .venv/bin/python benchmarks/probe_unrolled.py gen      # training caches, val + test LAZ
    .venv/bin/python benchmarks/probe_unrolled.py randla   # RandLA `tunnel` on val + test LAZ
    .venv/bin/python benchmarks/probe_unrolled.py train [--minutes 30] [--variant shape]
    .venv/bin/python benchmarks/probe_unrolled.py eval     # table, speed, picture, moshnet

The data (training caches, val + test LAZ, RandLA's predictions) live under --work (default
/tmp/probe); a trained model, its curve and the evaluation go to --out (default: --work), so a
later round reuses the data:

    .venv/bin/python benchmarks/probe_unrolled.py train --variant shape-sharp-deep \
        --minutes 27 --out /tmp/probe2
    .venv/bin/python benchmarks/probe_unrolled.py eval --out /tmp/probe2 --reps 5 \
        --previous /tmp/probe/results.json

Screening: ``train --steps 150 --n-train 40 --val-every 4 --out /tmp/probe2/screen-shape``
(a step budget, so that runs side by side on a loaded machine compare).

Training data: the presets the default model was trained on (``any`` and ``any-rough``, in its
240:160 proportion) with seed 300 (the default model used 0, its validation 1); validation:
seed 301; test: bench_generalise's sets (seeds 5000+, 12 m). No choice is fitted to
real scans: moshnet-1-1 is only scored at the end.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "real"
TRAIN_SEED, VAL_SEED = 300, 301
CLASSES = ("lining", "pavement", "noise", "ancillary")


def log(*a):
    print(*a, flush=True)


# --- data -------------------------------------------------------------------------------------

def gen(work: Path, n_any: int, n_rough: int, n_val: int, n_test: int):
    from tunnelclean.labels import get_scheme
    from unrolled_probe import tunnel_local
    from tunnelclean.synth.generator import generate
    from tunnelclean.synth.writer import sample_seed, write_sample
    from tunnelclean_schemas.synth import load_preset

    sch = get_scheme("full")
    t0 = time.perf_counter()
    # validation LAZ (both routes read them), then the bench_generalise test sets
    vdir = work / "val"
    vdir.mkdir(parents=True, exist_ok=True)
    for preset in ("any", "any-rough"):
        p = load_preset(preset)
        for i in range(n_val):
            stem = vdir / f"{preset}_{i:03d}"
            if not stem.with_suffix(".laz").exists():
                write_sample(stem, generate(p, sample_seed(VAL_SEED, i)), p, VAL_SEED, i)
    log(f"val: {len(list(vdir.glob('*.laz')))} files ({time.perf_counter() - t0:.0f} s)")
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_generalise import make_sets

    sets = make_sets(work / "sets", n_test, 12.0)
    log(f"test sets: {len(sets)} x {n_test} ({time.perf_counter() - t0:.0f} s)")
    tdir = work / "train"
    tdir.mkdir(parents=True, exist_ok=True)
    for preset, n in (("any", n_any), ("any-rough", n_rough)):
        p = load_preset(preset)
        for i in range(n):
            f = tdir / f"{preset}_{i:03d}.npz"
            if f.exists():
                continue
            t = generate(p, sample_seed(TRAIN_SEED, i))
            loc = tunnel_local(t.xyz).astype(np.float32)
            np.savez(f, local=loc, labels=sch.codes_to_index(t.classification).astype(np.int8),
                     variant=t.truth["recipe"].get("variant", ""))
    log(f"train: {len(list(tdir.glob('*.npz')))} tunnels ({time.perf_counter() - t0:.0f} s)")


def test_files(work: Path) -> dict[str, list[Path]]:
    """Set name -> LAZ files: the validation set, then each test set."""
    out = {"val: any": sorted((work / "val").glob("any_*.laz")),
           "val: any-rough": sorted((work / "val").glob("any-rough_*.laz"))}
    for d in sorted((work / "sets").iterdir()):
        kind, _, name = d.name.partition("-")
        out[f"{kind}: {name}"] = sorted(d.glob("*.laz"))
    return out


def file_key(f: Path) -> str:
    return f"{f.parent.name}__{f.stem}"


# --- RandLA -----------------------------------------------------------------------------------

def randla_run(f: Path, out: Path) -> tuple[np.ndarray, dict]:
    from tunnelclean.denoise import denoise
    from tunnelclean.io import read
    from tunnelclean_schemas.denoise import DenoiseParams

    s = denoise(DenoiseParams(input=f, out=out, model="tunnel", overwrite=True))
    lab = read(out / s["outputs"]["labelled"]).attributes["classification"]
    return np.asarray(lab, np.uint8), s


def randla(work: Path, threads: int):
    torch.set_num_threads(threads)
    rdir = work / "randla"
    rdir.mkdir(exist_ok=True)
    for name, files in test_files(work).items():
        for f in files:
            dst = rdir / f"{file_key(f)}.npz"
            if dst.exists():
                continue
            t = time.perf_counter()
            codes, s = randla_run(f, work / "randla_runs" / file_key(f))
            np.savez(dst, codes=codes, total_s=s["total_s"],
                     timings=json.dumps(s["timings_s"]), qa=s["qa"]["status"])
            log(f"randla {name:28s} {f.stem:20s} {len(codes):>9,d} pts  "
                f"{time.perf_counter() - t:6.1f} s  guard {s['qa']['status']}")


# --- the probe --------------------------------------------------------------------------------

def load_items(files: list[Path], labelled_laz: bool, cfg):
    from tunnelclean.io import read
    from tunnelclean.labels import get_scheme
    from unrolled_probe import make_item, tunnel_local

    sch = get_scheme("full")
    items = []
    for f in files:
        if labelled_laz:
            c = read(f)
            loc = tunnel_local(c.world)
            lab = sch.codes_to_index(c.attributes["classification"])
        else:
            z = np.load(f)
            loc, lab = z["local"], z["labels"].astype(np.int64)
        items.append(make_item(loc, lab, cfg, name=f.stem))
    return items


def train(work: Path, out: Path, variant: str, minutes: float, steps: int, n_train: int,
          val_every: int, seed: int):
    from unrolled_probe import VARIANTS, TrainConfig, train_unrolled

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    cfg = VARIANTS[variant]
    files = sorted((work / "train").glob("*.npz"))
    if n_train:          # an even subset, both presets in proportion
        files = files[:: max(len(files) // n_train, 1)][:n_train]
    tr = load_items(files, False, cfg)
    va = load_items(sorted((work / "val").glob("*.laz")), True, cfg)
    n_tr = sum(len(it.labels) for it in tr)
    m_tr = sum(it.n_rows for it in tr) * 0.05
    log(f"unrolled {len(tr)} train tunnels ({n_tr:,} points, {m_tr:.0f} m) and {len(va)} val "
        f"in {time.perf_counter() - t0:.0f} s")
    tc = TrainConfig(budget_s=minutes * 60, budget_steps=steps, val_every=val_every, seed=seed,
                     steps_per_epoch=50 if steps else 100)
    model, curve = train_unrolled(tr, va, tc, log_fn=log, checkpoint=out / "unrolled.pt")
    curve.update(train_points=n_tr, train_metres=m_tr, train_tunnels=len(tr), variant=variant,
                 prep_s=time.perf_counter() - t0 - curve["wall_s"])
    (out / "curve.json").write_text(json.dumps(curve, indent=1))
    log(f"trained {curve['steps']} steps, {curve['passes']:.2f} passes, {curve['wall_s']:.0f} s; "
        f"best val mIoU {100 * curve['best_val_miou']:.2f} (epoch {curve['best_epoch']})")


def load_model(out: Path):
    from unrolled_probe import UnrolledNet, grid_config

    ck = torch.load(out / "unrolled.pt", weights_only=True)
    m = UnrolledNet(grid_config(ck))
    m.load_state_dict(ck["state"])
    return m.eval()


def probe_route(model, f: Path, out: Path | None = None) -> tuple[np.ndarray, dict, object]:
    """File -> class codes per point, as a denoise route would: read, fit the axis, unroll,
    predict (every point), optionally write the labelled LAZ. Returns codes, timings, unrolled."""
    from tunnelclean.geometry.axis import near_bulk
    from tunnelclean.io import read, write
    from tunnelclean.labels import get_scheme
    from unrolled_probe import predict_unrolled, tunnel_local, unroll

    sch = get_scheme("full")
    tm = {}
    t = time.perf_counter()
    c = read(f)
    tm["read"] = time.perf_counter() - t
    t = time.perf_counter()
    loc = tunnel_local(c.world)
    near = near_bulk(loc)
    tm["axis"] = time.perf_counter() - t
    t = time.perf_counter()
    u = unroll(loc[near], model.cfg)
    tm["unroll"] = time.perf_counter() - t
    t = time.perf_counter()
    p = predict_unrolled(model, u)
    tm["network"] = time.perf_counter() - t
    idx = np.full(len(loc), sch.index("noise"))
    idx[near] = p.argmax(1)
    codes = sch.index_to_codes(idx)
    if out is not None:
        t = time.perf_counter()
        out.mkdir(parents=True, exist_ok=True)
        write(out / f"{f.stem}_labelled.laz", c, classification=codes)
        tm["write"] = time.perf_counter() - t
    tm["total"] = sum(tm.values())
    return codes, tm, (u, near, c)


def _cm(t, p, k=4):
    return np.bincount(t * k + p, minlength=k * k).reshape(k, k)


def _scores(cm):
    from tunnelclean.metrics import scores

    return scores(cm, list(CLASSES))


BANDS = ((-9, 0.10, "<10 cm"), (0.10, 0.30, "10-30 cm"), (0.30, 1.0, "30-100 cm"), (1.0, 99, ">1 m"))


def evaluate(work: Path, out_dir: Path, speed_reps: int, previous: Path | None = None):
    from tunnelclean.labels import get_scheme

    torch.set_num_threads(1)
    sch = get_scheme("full")
    model = load_model(out_dir)
    curve = json.loads((out_dir / "curve.json").read_text())
    res, band = {}, {m: np.zeros((len(BANDS), 4, 4), np.int64) for m in ("probe", "randla")}
    pics = None
    t0 = time.perf_counter()
    for name, files in test_files(work).items():
        cms = {"probe": np.zeros((4, 4), np.int64), "randla": np.zeros((4, 4), np.int64)}
        for f in files:
            codes, tm, (u, near, c) = probe_route(model, f)
            truth = sch.codes_to_index(c.attributes["classification"])
            pr = sch.codes_to_index(codes)
            rz = np.load(work / "randla" / f"{file_key(f)}.npz")
            rp = sch.codes_to_index(rz["codes"])
            depth = np.zeros(len(truth), np.float32)
            depth[near] = u.depth
            for m, pred in (("probe", pr), ("randla", rp)):
                cms[m] += _cm(truth, pred)
                for b, (lo, hi, _) in enumerate(BANDS):
                    sel = (depth >= lo) & (depth < hi)
                    band[m][b] += _cm(truth[sel], pred[sel])
            if pics is None and name == "val: any" and f.stem == "any_004":
                pics = (f, u, near, truth, pr, rp)
        res[name] = {m: _scores(cm) for m, cm in cms.items()}
        res[name]["n_points"] = int(cms["probe"].sum())
        log(f"{name:28s} probe mIoU {100 * res[name]['probe']['miou']:6.2f}   "
            f"randla mIoU {100 * res[name]['randla']['miou']:6.2f}")
    log(f"(accuracy pass {time.perf_counter() - t0:.0f} s)")
    speed = speed_test(work, out_dir, model, speed_reps)
    mosh = moshnet(work, out_dir, model)
    bands = {m: [{"band": lab, **_scores(band[m][b])} for b, (_, _, lab) in enumerate(BANDS)]
             for m in band}
    out = {"sets": res, "speed": speed, "moshnet": mosh, "bands": bands, "curve": {
        k: curve.get(k) for k in ("params", "steps", "passes", "wall_s", "best_val_miou",
                                  "best_epoch", "train_points", "train_metres", "train_tunnels",
                                  "variant")}, "grid": model.cfg.model_dump()}
    if previous is not None and previous.exists():     # an earlier round's results.json
        prev = json.loads(previous.read_text())
        out["previous"] = {"path": str(previous), "miou": {
            n: r["probe"]["miou"] for n, r in prev["sets"].items()}}
    (out_dir / "results.json").write_text(json.dumps(out, indent=1, default=float))
    md = table(out, curve)
    (out_dir / "table.md").write_text(md)
    print(md)
    if pics is not None:
        picture(out_dir / "unrolled_val.png", model.cfg, *pics)
    plot_curve(out_dir / "curve.png", curve)


def speed_test(work: Path, out_dir: Path, model, reps: int) -> dict:
    """Both routes, file to labelled file, alternated ``reps`` times on the largest validation
    cloud and on moshnet-1-1 (a real TLS station: speed only, its labels are not used here)."""
    files = sorted((work / "val").glob("*.laz"), key=lambda f: f.stat().st_size)[-1:]
    if (REAL / "moshnet-1-1.laz").exists():
        files.append(REAL / "moshnet-1-1.laz")
    out = {}
    for f in files:
        from tunnelclean.io.las import read_header

        n = int(read_header(f).point_count)
        rec = {"points": n, "randla": [], "probe": [], "randla_inference": [], "probe_network": []}
        for r in range(reps):
            t = time.perf_counter()
            _, s = randla_run(f, out_dir / "speed" / "randla" / f.stem)
            rec["randla"].append(time.perf_counter() - t)
            rec["randla_inference"].append(sum(v for k, v in s["timings_s"].items()
                                               if "infer" in k or "segment" in k))
            t = time.perf_counter()
            _, tm, _ = probe_route(model, f, out_dir / "speed" / "probe" / f.stem)
            rec["probe"].append(time.perf_counter() - t)
            rec["probe_network"].append(tm["unroll"] + tm["network"])
            rec.setdefault("randla_timings", s["timings_s"])
            rec.setdefault("probe_timings", tm)
            log(f"speed {f.stem}: randla {rec['randla'][-1]:.1f} s (inference "
                f"{rec['randla_inference'][-1]:.1f}), probe {rec['probe'][-1]:.1f} s "
                f"(unroll+network {rec['probe_network'][-1]:.1f})")
        out[f.stem] = rec
    return out


def moshnet(work: Path, out_dir: Path, model) -> dict | None:
    """moshnet-1-1, lining (classification 1..6) vs other, as bench_generalise scores it."""
    f = REAL / "moshnet-1-1.laz"
    if not f.exists():
        return None
    from tunnelclean.metrics import confusion, scores

    codes, tm, (u, near, c) = probe_route(model, f)
    truth = (np.asarray(c.attributes["classification"]) >= 1).astype(int)
    pred = (codes == 64).astype(int)
    sc = scores(confusion(1 - truth, 1 - pred, 2), ["lining", "other"])
    out = {"probe": {"oa": sc["oa"], "miou": sc["miou"], "iou": sc["iou"]}}
    rz = work / "randla_moshnet.npz"
    if not rz.exists():
        rc, s = randla_run(f, work / "randla_runs" / "moshnet")
        np.savez(rz, codes=rc)
    rc = np.load(rz)["codes"]
    sr = scores(confusion(1 - truth, 1 - (rc == 64).astype(int), 2), ["lining", "other"])
    out["randla"] = {"oa": sr["oa"], "miou": sr["miou"], "iou": sr["iou"]}
    log(f"moshnet-1-1 lining vs other: probe OA {100 * sc['oa']:.2f} mIoU {100 * sc['miou']:.2f}; "
        f"randla OA {100 * sr['oa']:.2f} mIoU {100 * sr['miou']:.2f}")
    np.savez(out_dir / "probe_moshnet.npz", codes=codes)
    return out


def table(out: dict, curve: dict) -> str:
    pct = lambda v: "n/a" if v != v else f"{100 * v:.1f}"      # noqa: E731
    prev = out.get("previous", {}).get("miou")
    pc = (lambda n: f" {pct(prev.get(n, float('nan')))} |") if prev else (  # noqa: E731
        lambda n: "")
    L = ["| test set | points | probe mIoU |" + (" previous probe mIoU |" if prev else "")
         + " RandLA mIoU | probe IoU lin / pav / noise / anc | "
         "RandLA IoU lin / pav / noise / anc |",
         "|---|---:|---:|" + ("---:|" if prev else "") + "---:|---|---|"]
    for name, r in out["sets"].items():
        p, q = r["probe"], r["randla"]
        L.append(f"| {name} | {r['n_points']:,} | {pct(p['miou'])} |{pc(name)} {pct(q['miou'])} | "
                 + " / ".join(pct(p["iou"][c]) for c in CLASSES) + " | "
                 + " / ".join(pct(q["iou"][c]) for c in CLASSES) + " |")
    tests = [r for n, r in out["sets"].items() if not n.startswith("val")]
    names = [n for n in out["sets"] if not n.startswith("val")]
    prev_mean = (f" **{pct(np.mean([prev.get(n, float('nan')) for n in names]))}** |"
                 if prev else "")
    L.append(f"| **mean of the {len(tests)} test sets** | | "
             f"**{pct(np.mean([r['probe']['miou'] for r in tests]))}** |{prev_mean} "
             f"**{pct(np.mean([r['randla']['miou'] for r in tests]))}** | | |")
    if prev:
        L += ["", f"(previous probe: {out['previous']['path']})"]
    L += ["", "Recall of each true class by depth inside the envelope (all sets pooled):", "",
          "| depth | model | lining | pavement | noise | ancillary | points |", "|---|---|---:|---:|---:|---:|---:|"]
    for b in range(len(BANDS)):
        for m in ("probe", "randla"):
            s = out["bands"][m][b]
            L.append(f"| {s['band']} | {m} | " + " | ".join(pct(s["recall"][c]) for c in CLASSES)
                     + f" | {sum(s['support'].values()):,} |")
    L += ["", "Speed, file to labelled LAZ, 1 torch thread each, alternated (s; min / median / max):", "",
          "| cloud | points | RandLA route | probe route | RandLA inference stage | probe unroll+network | "
          "speed ratio (RandLA / probe, medians) |", "|---|---:|---:|---:|---:|---:|---:|"]
    for name, r in out["speed"].items():
        f3 = lambda v: f"{min(v):.1f} / {np.median(v):.1f} / {max(v):.1f}"   # noqa: E731
        L.append(f"| {name} | {r['points']:,} | {f3(r['randla'])} | {f3(r['probe'])} | "
                 f"{f3(r['randla_inference'])} | {f3(r['probe_network'])} | "
                 f"{np.median(r['randla']) / np.median(r['probe']):.2f} |")
    if out["moshnet"]:
        mo = out["moshnet"]
        L += ["", "| moshnet-1-1 lining vs other (evaluation only) | OA | mIoU |", "|---|---:|---:|",
              f"| probe | {pct(mo['probe']['oa'])} | {pct(mo['probe']['miou'])} |",
              f"| RandLA tunnel | {pct(mo['randla']['oa'])} | {pct(mo['randla']['miou'])} |"]
    c = out["curve"]
    L += ["", f"Probe ({c.get('variant') or 'base'}): {c['params']:,} parameters; {c['steps']} steps in {c['wall_s'] / 60:.1f} min, "
          f"{c['passes']:.1f} passes over {c['train_tunnels']} tunnels ({c['train_metres']:.0f} m, "
          f"{c['train_points']:,} points); best val mIoU {pct(c['best_val_miou'])} at epoch {c['best_epoch']}."]
    return "\n".join(L) + "\n"


def picture(path: Path, cfg, f: Path, u, near, truth, pr, rp):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import ListedColormap

    from unrolled_probe import cell_channels

    cmap = ListedColormap(["#bbbbbb", "#8c6d31", "#d62728", "#1f77b4", "white"])
    T = u.grid.shape[2]
    n_s = int(u.row.max()) + 1
    cell = u.row.astype(np.int64) * T + u.col

    def majority(lab):
        h = np.bincount(cell * 4 + lab, minlength=n_s * T * 4).reshape(n_s * T, 4)
        img = np.where(h.sum(1) > 0, h.argmax(1), 4)
        return img.reshape(n_s, T).T

    t, p, r = truth[near], pr[near], rp[near]
    wrong = np.bincount(cell, weights=(p != t), minlength=n_s * T) / np.maximum(
        np.bincount(cell, minlength=n_s * T), 1)
    ext = [0, n_s * 0.05, -180, 180]
    fig, ax = plt.subplots(5, 1, figsize=(12, 16), sharex=True)
    panels = [("truth (majority class per 5 cm x 0.94 deg cell)", majority(t), cmap, 0, 4),
              ("probe prediction", majority(p), cmap, 0, 4),
              ("RandLA tunnel prediction", majority(r), cmap, 0, 4),
              ("probe: share of the cell's points wrong", wrong.reshape(n_s, T).T, "magma", 0, 1),
              ("max depth inside the envelope in the cell (m)",
               u.grid[cell_channels(cfg).index("d_max"), :n_s].T, "viridis", 0, 1.0)]
    for a, (title, img, cm, lo, hi) in zip(ax, panels):
        im = a.imshow(img, origin="lower", aspect="auto", extent=ext, cmap=cm, vmin=lo, vmax=hi,
                      interpolation="nearest")
        a.set_title(title)
        a.set_ylabel("theta (deg)")
        if cm != cmap:
            fig.colorbar(im, ax=a, fraction=0.02)
    ax[-1].set_xlabel("chainage s (m)")
    from matplotlib.patches import Patch

    ax[0].legend(handles=[Patch(color=cmap(i), label=c) for i, c in enumerate(CLASSES)],
                 loc="upper right", ncol=4, fontsize=8)
    fig.suptitle(f"{f.name}: unrolled about the centreline (theta 0 = +x, 90 = up)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    log(f"picture: {path}")


def plot_curve(path: Path, curve: dict):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    e = curve["epochs"]
    w = [r["wall_s"] / 60 for r in e]
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].plot(w, [r["train_loss"] for r in e])
    ax[0].set_title("train loss")
    ax[1].plot(w, [100 * r["train_miou"] for r in e], label="train mIoU")
    ax[1].plot(w, [100 * r["val_miou"] for r in e], label="val mIoU")
    ax[1].legend()
    for a in ax:
        a.set_xlabel("minutes")
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("stage", choices=["gen", "randla", "train", "eval"])
    ap.add_argument("--work", type=Path, default=Path("/tmp/probe"), help="data folder")
    ap.add_argument("--out", type=Path, default=None, help="model + results (default: --work)")
    ap.add_argument("--variant", default="base", help="a configuration of unrolled_probe.VARIANTS")
    ap.add_argument("--steps", type=int, default=0, help="a step budget instead of --minutes")
    ap.add_argument("--n-train", type=int, default=0, help="train on a subset (0: all)")
    ap.add_argument("--val-every", type=int, default=2, help="val: every k-th point")
    ap.add_argument("--previous", type=Path, default=None,
                    help="eval: an earlier round's results.json, shown beside")
    ap.add_argument("--n-any", type=int, default=48)
    ap.add_argument("--n-rough", type=int, default=32)
    ap.add_argument("--n-val", type=int, default=6, help="validation tunnels per preset")
    ap.add_argument("--n-test", type=int, default=2, help="tunnels per bench_generalise test set")
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    a.work.mkdir(parents=True, exist_ok=True)
    a.out = a.out or a.work
    a.out.mkdir(parents=True, exist_ok=True)
    if a.stage == "gen":
        gen(a.work, a.n_any, a.n_rough, a.n_val, a.n_test)
    elif a.stage == "randla":
        randla(a.work, a.threads)
    elif a.stage == "train":
        train(a.work, a.out, a.variant, a.minutes, a.steps, a.n_train, a.val_every, a.seed)
    else:
        evaluate(a.work, a.out, a.reps, a.previous)


if __name__ == "__main__":
    main()
