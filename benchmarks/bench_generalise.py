"""How models generalise: tunnels and sensors unlike their training data, and the run guard.

    .venv/bin/python benchmarks/bench_generalise.py [--models tunnel,wuxi,unrolled=tunnel-unrolled] [--n 3]
        [--length 12] [--out out/generalise] [--real ../shared/data/real] [--only synth|real]

Prints, for every model:

- synthetic test sets made with unseen seeds (5000 and up; training used 0, validation 1): one
  set per profile family of the ``any`` preset (sensors drawn as in training), one per sensor
  model (families drawn as in training), and one of rough unlined rock (the ``any-rough``
  preset's horseshoe and NATM kinds with its sensors); mIoU in the model's own class scheme, and the guard's
  verdict (how many runs came out ``suspect``); then, below the mean, one set of the ``any-artefacts``
  preset (bulk grain for UAV, fading lines for the laser scanners, beside the clusters);
- moshnet-1-1 (real metro TLS, labelled): OA / mIoU of lining (classification 1..6) vs other;
- ringo (real horseshoe railway tunnel, profile scanner, unlabelled): the guard's figures, the
  share of the surface kept (envelope voxels, above the floor, kept) and the share of the voxels
  more than 12 cm inside the envelope that were removed (the fixtures hanging inside it).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def make_sets(out: Path, n: int, length: float) -> dict[str, list[Path]]:
    from tunnelclean_schemas.synth import load_preset
    from tunnelclean.synth.generator import generate
    from tunnelclean.synth.writer import write_sample

    p = load_preset("any")
    rough = load_preset("any-rough")
    art = load_preset("any-artefacts")
    sets: dict[str, list[Path]] = {}
    groups = [("family", v.name, p, [v], p.sensors) for v in p.variants] + \
             [("sensor", s.name, p, p.variants, [s]) for s in p.sensors] + \
             [("rough", "unlined-rock", rough,
               [v for v in rough.variants if (v.set.get("rock") or {}).get("octaves", 1) > 1],
               rough.sensors)] + \
             [("artefacts", "grain-and-streaks", art, art.variants, art.sensors)]
    for k, (kind, name, p, variants, sensors) in enumerate(groups):
        folder = out / f"{kind}-{name}"
        folder.mkdir(parents=True, exist_ok=True)
        files = []
        for i in range(n):
            stem = folder / f"{name}_{i:03d}"
            if not stem.with_suffix(".laz").exists():
                rng = np.random.default_rng([5000 + k, i])
                v = variants[int(rng.integers(len(variants)))]
                w = np.array([s.weight for s in sensors], float)
                s = sensors[int(rng.choice(len(sensors), p=w / w.sum()))]
                q = p.with_variant(v, s).model_copy(update={"length": length})
                write_sample(stem, generate(q, rng), q, 5000 + k, i)
            files.append(stem.with_suffix(".laz"))
        sets[f"{kind}: {name}"] = files
    return sets


def run(cloud: Path, model: str, out: Path) -> tuple[dict, Path]:
    """Denoise ``cloud`` with ``model`` (a model name, RandLA-Net; ``METHOD=MODEL``: that
    method with that model, e.g. ``unrolled=tunnel-unrolled``)."""
    from tunnelclean_schemas.denoise import DenoiseParams
    from tunnelclean.denoise import denoise

    method, _, name = model.rpartition("=")
    s = denoise(DenoiseParams(input=cloud, out=out, model=name, method=method or "randla",
                              overwrite=True))
    return s, out / s["outputs"]["labelled"]


def score(cm: np.ndarray, classes) -> dict:
    from tunnelclean.metrics import scores

    return scores(cm, list(classes))


def synthetic(models: list[str], sets: dict, work: Path) -> dict:
    from tunnelclean.labels import get_scheme
    from tunnelclean.io import read
    from tunnelclean.metrics import confusion

    res = {}
    for m in models:
        for name, files in sets.items():
            cm, suspect, sch = None, 0, None
            for f in files:
                s, lab = run(f, m, work / Path(m).name / f.stem)
                sch = get_scheme(s["scheme"])
                truth = sch.codes_to_index(read(f).attributes["classification"])
                pred = sch.codes_to_index(read(lab).attributes["classification"])
                c = confusion(truth, pred, sch.num_classes)
                cm = c if cm is None else cm + c
                suspect += s["qa"]["status"] == "suspect"
            sc = score(cm, sch.classes)
            res[(m, name)] = {"miou": sc["miou"], "oa": sc["oa"], "suspect": suspect,
                              "runs": len(files), "iou": sc["iou"]}
            print(f"  {m:8s} {name:30s} mIoU {100 * sc['miou']:6.2f}  OA {100 * sc['oa']:6.2f}  "
                  f"suspect {suspect}/{len(files)}", flush=True)
    return res


def moshnet(models: list[str], real: Path, work: Path) -> dict:
    from tunnelclean.io import read
    from tunnelclean.metrics import confusion

    f = real / "moshnet-1-1.laz"
    truth = (read(f).attributes["classification"] >= 1).astype(int)     # 1 lining, 0 other
    out = {}
    for m in models:
        s, lab = run(f, m, work / Path(m).name / "moshnet")
        pred = (read(lab).attributes["classification"] == 64).astype(int)
        sc = score(confusion(1 - truth, 1 - pred, 2), ["lining", "other"])
        out[m] = {"oa": sc["oa"], "miou": sc["miou"], "qa": s["qa"]["status"],
                  "surface_removed": s["qa"]["surface_removed"]}
        print(f"  {m:8s} moshnet-1-1  OA {100 * sc['oa']:6.2f}  mIoU {100 * sc['miou']:6.2f}  "
              f"guard {s['qa']['status']}", flush=True)
    return out


def surface_figures(lab: Path, scheme_name: str, slab: float = 0.5) -> dict:
    """From a labelled output's 4 cm voxels, per ``slab`` of chainage (ringo: one measured
    profile per 0.5 m, so the envelope is that profile's own surface, however rough the rock is
    along the tunnel), above the floor band (as the guard): the share of the envelope (the
    surface) kept, and the share of the voxels more than 12 cm inside it (what hangs inside:
    fixtures, cables, catenary) removed. The envelope is open (``close_deg`` 0, as the
    network's envelope feature): the guard's closed one bridges dips up to 45 degrees wide
    (pipes on the wall hiding it) and would count the lining in ringo's niches as fixtures
    (same labels: 28 % of the fixtures "removed" instead of 91 %)."""
    from tunnelclean.labels import get_scheme
    from tunnelclean.denoise.qa import QAThresholds, label_groups, surface_band
    from tunnelclean.geometry.axis import axis_sample_step, fit_centreline
    from tunnelclean.geometry.voxel import voxel_downsample
    from tunnelclean.io import read

    th = QAThresholds(close_deg=0.0)
    c = read(lab)
    xyz = c.world
    cl = fit_centreline(xyz[:: axis_sample_step(len(xyz))])
    g = voxel_downsample(xyz, 0.04)
    loc = cl.to_local(xyz[g.index])
    sch = get_scheme(scheme_name)
    keep = np.array([k in sch.keep for k in sch.classes])[
        sch.codes_to_index(c.attributes["classification"][g.index])]
    env_kept = env_n = deep_removed = deep_n = 0
    for sel in label_groups(np.floor(loc[:, 0] / slab).astype(np.int64)):
        if len(sel) < 100:
            continue
        depth, env, above = surface_band(loc[sel], th)
        deep = (depth > 0.12) & above
        env_n += int(env.sum())
        env_kept += int((env & keep[sel]).sum())
        deep_n += int(deep.sum())
        deep_removed += int((deep & ~keep[sel]).sum())
    return {"surface_kept": env_kept / max(env_n, 1), "inside_removed": deep_removed / max(deep_n, 1)}


def ringo(models: list[str], real: Path, work: Path) -> dict:
    """Guard figures, surface kept and fixtures removed, from the labelled output's voxels."""
    f = real / "ringo.laz"
    out = {}
    for m in models:
        s, lab = run(f, m, work / Path(m).name / "ringo")
        fig = surface_figures(lab, s["scheme"])
        q = s["qa"]
        out[m] = {"qa": q["status"], "surface_removed": q["surface_removed"],
                  "median_coverage": q["median_coverage"],
                  "stations_flagged": f"{q['stations_flagged']}/{q['stations_judged']}",
                  **fig}
        print(f"  {m:8s} ringo  guard {q['status']:7s} surface kept {100 * out[m]['surface_kept']:6.2f} %"
              f"  fixtures (>12 cm inside) removed {100 * out[m]['inside_removed']:6.2f} %  "
              f"stations flagged {out[m]['stations_flagged']}", flush=True)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", default="tunnel,wuxi,dpt")
    ap.add_argument("--n", type=int, default=3, help="samples per synthetic test set")
    ap.add_argument("--length", type=float, default=12.0, help="m per synthetic sample")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "generalise")
    ap.add_argument("--real", type=Path, default=ROOT.parent / "shared" / "data" / "real")
    ap.add_argument("--only", choices=["synth", "real"], default=None)
    a = ap.parse_args()
    models = [m for m in a.models.split(",") if m]
    t0 = time.perf_counter()
    result = {"models": models}
    if a.only != "real":
        sets = make_sets(a.out / "sets", a.n, a.length)
        print(f"synthetic test sets ({a.n} x {a.length:g} m each, seeds 5000+):", flush=True)
        syn = synthetic(models, sets, a.out / "runs")
        result["synthetic"] = {f"{m} | {s}": v for (m, s), v in syn.items()}
        # the mean is over the sets of the models' table (13 and rough rock); the artefacts set (noise
        # types no shipped model was trained on) is printed below it
        names = [n for n in sets if not n.startswith("artefacts")]
        print("\n| test set | " + " | ".join(f"{m} mIoU / lining IoU (%)" for m in models) + " |")
        print("|---|" + "---:|" * len(models))
        def row(n):
            print(f"| {n} | " + " | ".join(
                f"{100 * syn[(m, n)]['miou']:.2f} / {100 * syn[(m, n)]['iou']['lining']:.2f}"
                + (f" ({syn[(m, n)]['suspect']} suspect)" if syn[(m, n)]["suspect"] else "")
                for m in models) + " |")

        for n in names:
            row(n)
        print("| mean | " + " | ".join(
            f"{100 * np.mean([syn[(m, n)]['miou'] for n in names]):.2f} / "
            f"{100 * np.mean([syn[(m, n)]['iou']['lining'] for n in names]):.2f}"
            for m in models) + " |")
        for n in (n for n in sets if n not in names):
            row(n)
    if a.only != "synth":
        if not a.real.is_dir():
            print(f"real scans not found at {a.real}: skipped")
        else:
            print("\nreal scans:", flush=True)
            result["moshnet"] = moshnet(models, a.real, a.out / "runs")
            result["ringo"] = ringo(models, a.real, a.out / "runs")
            print("\n| model | moshnet OA / mIoU (%) | moshnet guard | ringo guard | ringo surface "
                  "removed (guard) | ringo surface kept | ringo fixtures removed |")
            print("|---|---:|---|---|---:|---:|---:|")
            for m in models:
                mo, ri = result["moshnet"][m], result["ringo"][m]
                print(f"| {m} | {100 * mo['oa']:.2f} / {100 * mo['miou']:.2f} | {mo['qa']} | "
                      f"{ri['qa']} ({ri['stations_flagged']} stations) | "
                      f"{100 * ri['surface_removed']:.1f} % | {100 * ri['surface_kept']:.1f} % | "
                      f"{100 * ri['inside_removed']:.1f} % |")
    result["wall_s"] = time.perf_counter() - t0
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "generalise.json").write_text(json.dumps(result, indent=1, default=str))
    print(f"\n({result['wall_s']:.0f} s; {a.out / 'generalise.json'})")


if __name__ == "__main__":
    main()
