"""End-to-end denoise against open3d's SOR filter with its own I/O, on the same clouds, in one run.

    .venv/bin/python benchmarks/bench_denoise.py [--clouds tls,photo] [--points 9e6]
        [--method randla[,unrolled]] [--model tunnel[,tunnel-unrolled]] [--repeats 5]
        [--stride 0.5] [--slabs vote|centre] [--outputs ...]

Clouds: ``tls`` is the real metro TLS station ../shared/data/real/moshnet-1-1.laz (1.6 M points;
skipped with a note when absent), ``photo`` a photogrammetry-like synthetic road tunnel at 1 cm
with colour (LAZ, point format 7, about 9 M points, made once into --work).

"End to end" is read to write: ingest, axis, tiles, voxels, inference, merge, the LAZ outputs and
summary.json, with the default model; ``--method randla,unrolled --model tunnel,tunnel-unrolled``
times both networks, each round running every method and then SOR. SOR (K=10, sigma=1) is timed as its users run it: laspy
reads the LAZ, open3d filters, laspy writes the kept points. Each run is its own process (so its
peak RSS is its own); the two alternate, ``--repeats`` rounds, and the ratio SOR time / ours is
taken per round (min / median / max; above 1 means ours is faster). Printed as well: each stage's
median time, the physical floors measured on the same cloud in the same run (decoding the LAZ,
encoding the records we write, the network's forward pass over every voxel once), and the
accuracy of our labels (tls: lining = classification 1..6 against the rest; photo: the
generator's own labels in the model's scheme).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TLS = ROOT.parent / "shared" / "data" / "real" / "moshnet-1-1.laz"

OURS = r"""
import json, resource, sys, time
t0 = time.perf_counter()
from tunnelclean.denoise import denoise
from tunnelclean_schemas.denoise import DenoiseParams
kw = json.loads(sys.argv[3])
s = denoise(DenoiseParams(input=sys.argv[1], out=sys.argv[2], overwrite=True, **kw))
print(json.dumps({"wall": time.perf_counter() - t0, "timings": s["timings_s"], "voxels": s["voxels"],
                  "tiles": len(s["tiles"]), "voxel": s["voxel"], "labelled": s["outputs"]["labelled"],
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

SOR = r"""
import json, resource, sys, time
t0 = time.perf_counter()
import laspy, numpy as np, open3d as o3d
las = laspy.read(sys.argv[1])
t_read = time.perf_counter() - t0
xyz = np.c_[las.x, las.y, las.z]
pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz - xyz.mean(axis=0)))
t1 = time.perf_counter()
_, idx = pcd.remove_statistical_outlier(nb_neighbors=10, std_ratio=1.0)
t_sor = time.perf_counter() - t1
t2 = time.perf_counter()
kept = laspy.LasData(header=las.header, points=las.points[np.asarray(idx)])
kept.write(sys.argv[2])
t_write = time.perf_counter() - t2
print(json.dumps({"wall": time.perf_counter() - t0, "read": t_read, "filter": t_sor, "write": t_write,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""

FLOORS = r"""
import json, sys, time
import laspy, numpy as np, torch
from tunnelclean.io import read
from tunnelclean.denoise.arrays import voxelize_tile, grid_origin_of
from tunnelclean.geometry.axis import axis_sample_step, fit_centreline
from tunnelclean.denoise.methods import MethodSpec, get_method
path, out = sys.argv[1], sys.argv[2]
t0 = time.perf_counter(); las = laspy.read(path); decode = time.perf_counter() - t0
t0 = time.perf_counter(); las.write(out); encode = time.perf_counter() - t0
m = get_method(MethodSpec(method=sys.argv[4], model=sys.argv[3], device="auto", stride=1.0, options="{}"))
c = read(path); xyz = c.world
cl = fit_centreline(xyz[::axis_sample_step(len(xyz))], "auto")
g = voxelize_tile(xyz, m.voxel, grid_origin_of(path, xyz.min(axis=0)))
if sys.argv[4] == "randla":
    sel = g.index[: 20 * m.cfg.num_points]          # a sample of voxels, each predicted once
    loc = cl.to_local(xyz[sel])
    from tunnelclean.model.patches import make_tile
    from tunnelclean.model.predict import predict_tile
    tile = make_tile(loc)
    predict_tile(m.model, make_tile(loc[: m.cfg.num_points]), m.cfg, stride=1.0)   # warm-up
    t0 = time.perf_counter(); predict_tile(m.model, tile, m.cfg, stride=1.0); t = time.perf_counter() - t0
else:                               # the unrolled network: every voxel of the cloud, one grid
    sel = g.index
    loc = cl.to_local(xyz[sel])
    t0 = time.perf_counter(); m.predict(loc, xyz[sel], {}); t = time.perf_counter() - t0
print(json.dumps({"decode": decode, "encode": encode, "records": len(las.points),
                  "voxels": len(g), "forward_per_voxel": t / len(sel)}))
"""


def make_photo(path: Path, points: float) -> None:
    from tunnelclean_schemas.synth import apply_overrides, load_preset
    from tunnelclean.io import PointCloud, write
    from tunnelclean.synth import generate

    per_m = 139_000                                   # dpt preset at 1 cm: about 139 k points/m
    p = apply_overrides(load_preset("dpt"), {"length": points / per_m, "resolution": 0.01,
                                             "pose.offset": [512000.0, 5402000.0, 120.0]})
    t = generate(p, 3)
    rng = np.random.default_rng(0)
    base = np.where(t.classification[:, None] == 2, [90, 90, 95], [170, 165, 150]).astype(float)
    rgb = np.clip(base + rng.normal(0, 12, (len(t), 3)), 0, 255) * 257
    attrs = {"red": rgb[:, 0].astype(np.uint16), "green": rgb[:, 1].astype(np.uint16),
             "blue": rgb[:, 2].astype(np.uint16), "classification": t.classification}
    write(path, PointCloud(xyz=t.xyz, attributes=attrs), scale=0.001)


def child(code: str, *args) -> dict:
    r = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True,
                       text=True, cwd=ROOT)
    if r.returncode:
        raise SystemExit(f"benchmark child failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def accuracy(kind: str, cloud: Path, labelled: Path, model: str) -> str:
    from tunnelclean.io import read
    from tunnelclean.labels import get_scheme
    from tunnelclean.metrics import confusion, scores
    from tunnelclean.model.store import read_record, resolve_model_dir

    pred = np.asarray(read(labelled).attributes["classification"])
    truth = np.asarray(read(cloud).attributes["classification"])
    if kind == "tls":
        sc = scores(confusion((truth > 0).astype(int), (pred == 64).astype(int), 2))
        return f"OA {100 * sc['oa']:.2f} %, mIoU {100 * sc['miou']:.2f} % (lining vs other)"
    scheme = get_scheme(read_record(resolve_model_dir(model))["scheme"])
    sc = scores(confusion(scheme.codes_to_index(truth), scheme.codes_to_index(pred),
                          scheme.num_classes))
    return f"OA {100 * sc['oa']:.2f} %, mIoU {100 * sc['miou']:.2f} % ({scheme.name} scheme)"


def spread(a) -> str:
    a = np.asarray(a, float)
    return f"{a.min():.2f} / {np.median(a):.2f} / {a.max():.2f}"


def main():
    from tunnelclean.defaults import DEFAULT_MODEL

    ap = argparse.ArgumentParser()
    ap.add_argument("--clouds", default="tls,photo")
    ap.add_argument("--points", type=float, default=9e6)
    ap.add_argument("--model", default=DEFAULT_MODEL,
                    help="model, or a comma list of one per --method")
    ap.add_argument("--method", default="randla",
                    help="randla or unrolled, or a comma list (each method and SOR alternate)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--stride", type=float, default=None)
    ap.add_argument("--slabs", default=None, help="vote (default) or centre")
    ap.add_argument("--outputs", default=None, help="e.g. labelled,clean (default: all three)")
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "tunnelclean-bench")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    methods = args.method.split(",")
    models = args.model.split(",")
    if len(models) != len(methods):
        raise SystemExit(f"--model gives {len(models)} models for {len(methods)} methods")
    base = {}
    for k in ("stride", "slabs"):
        if getattr(args, k) is not None:
            base[k] = getattr(args, k)
    if args.outputs:
        base["outputs"] = [o.strip() for o in args.outputs.split(",")]
    runs = {f"{me}:{mo}": {**base, "method": me, "model": mo} for me, mo in zip(methods, models)}
    clouds = {}
    for kind in args.clouds.split(","):
        if kind == "tls":
            if TLS.exists():
                clouds["tls"] = TLS
            else:
                print(f"note: {TLS} not found, the TLS station is skipped")
        elif kind == "photo":
            photo = args.work / f"photo_{args.points / 1e6:g}M.laz"
            if not photo.exists():
                make_photo(photo, args.points)
            clouds["photo"] = photo
        else:
            raise SystemExit(f"unknown cloud {kind!r}: tls or photo")
    if args.repeats < 5:
        print(f"note: {args.repeats} rounds; figures for the README need at least 5")
    import laspy

    rows, stages, notes = [], [], []
    for kind, cloud in clouds.items():
        n = laspy.open(cloud).header.point_count
        ours, sor = {r: [] for r in runs}, []
        for _ in range(args.repeats):               # each round: every method, then SOR
            for r, kw in runs.items():
                ours[r].append(child(OURS, cloud, args.work / f"out-{kind}-{kw['method']}",
                                     json.dumps(kw)))
            sor.append(child(SOR, cloud, args.work / f"sor-{kind}.laz"))
        t_sor = np.median([s["wall"] for s in sor])
        for r, kw in runs.items():
            mine = ours[r]
            fl = child(FLOORS, cloud, args.work / f"floor-{kind}.laz", kw["model"], kw["method"])
            ratio = [s["wall"] / o["wall"] for o, s in zip(mine, sor)]
            t_ours = np.median([o["wall"] for o in mine])
            rows.append(f"| {kind} ({cloud.name}) | {r} | {n:,} | {t_ours:.1f} | "
                        f"{n / t_ours / 1e6:.2f} | {t_sor:.1f} | {n / t_sor / 1e6:.2f} | "
                        f"{spread(ratio)} | {max(o['peak_mb'] for o in mine):.0f} / "
                        f"{max(s['peak_mb'] for s in sor):.0f} |")
            med = {k: float(np.median([o["timings"].get(k, 0.0) for o in mine]))
                   for k in mine[0]["timings"]}
            o0 = mine[0]
            stages.append((f"{kind} {r}", med, t_ours))
            labelled = args.work / f"out-{kind}-{kw['method']}" / o0["labelled"]
            notes.append(
                f"- {kind}, {r}: {o0['voxels']:,} voxels of {o0['voxel']} m in {o0['tiles']} "
                f"tile(s); floors on this cloud: decoding the LAZ {fl['decode']:.2f} s, encoding its "
                f"{fl['records']:,} records once {fl['encode']:.2f} s, the network over every voxel "
                f"once {fl['forward_per_voxel'] * o0['voxels']:.2f} s "
                f"({1 / fl['forward_per_voxel'] / 1e3:.0f} k voxels/s); SOR's filter alone "
                f"{np.median([s['filter'] for s in sor]):.2f} s, its reading "
                f"{np.median([s['read'] for s in sor]):.2f} s and writing "
                f"{np.median([s['write'] for s in sor]):.2f} s; accuracy of our labels: "
                f"{accuracy(kind, cloud, labelled, kw['model'])}")
    print(f"methods {', '.join(runs)}, options {json.dumps(base)}, {args.repeats} rounds, each "
          "round every method then SOR, each run its own process")
    print("| cloud | method:model | points | ours, median (s) | ours (M points/s) | SOR "
          "read+filter+write, median (s) | SOR (M points/s) | SOR time / ours min / median / max | "
          "peak RSS ours / SOR (MB) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    print("\n".join(rows))
    names = list(dict.fromkeys(k for _, med, _ in stages for k in med))
    print("\nStage times of our run (median of the rounds, s; the process also starts Python and "
          "imports torch):\n")
    print("| cloud | " + " | ".join(names) + " | stages | process |")
    print("|---|" + "---:|" * (len(names) + 2))
    for kind, med, t in stages:
        print(f"| {kind} | " + " | ".join(f"{med.get(k, 0.0):.2f}" for k in names) +
              f" | {sum(med.values()):.2f} | {t:.2f} |")
    print()
    print("\n".join(notes))


if __name__ == "__main__":
    main()
