"""The README's pictures and figures of the multi-arc sections, from synthetic tunnels only.

    .venv/bin/python docs/make_arcs_figures.py [--keep DIR]

Two epochs of a 20 m horseshoe railway tunnel (8.5 m wide, 6.4 m high, 1 cm sampling, 1 mm
noise, track, walkway and cables as on the ``any`` preset's rail kind): in the second the crown
has settled 10 mm, each wall has moved 4 mm in, and two local bulges push the lining in. Both
are sectioned with ``--fit arcs`` against the design profile on the first epoch's axis, then
compared. Writes docs/img/arcs_section.png, arcs_deviation.png, arcs_span_crown.png and
arcs_change.png, and prints the accuracy figures quoted in the README.
"""
from __future__ import annotations

import argparse
import json
import shutil
import tempfile
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from tunnelclean.io import PointCloud, write
from tunnelclean.section_tables import compare_epochs, run_sections
from tunnelclean.synth import generate
from tunnelclean_schemas.sections import CompareParams, SectionsParams
from tunnelclean_schemas.synth import SynthParams

OUT = Path(__file__).resolve().parent / "img"
WALL = float(np.degrees(np.arcsin(2.15 / 8.5)))
DESIGN = f"""name: horseshoe 8.5 x 6.4 (design)
profile:
  - arc: {{cx: -4.25, cy: 0.0, radius: 8.5, start_deg: {-WALL:.4f}, end_deg: 0.0}}
  - arc: {{cx: 0.0, cy: 0.0, radius: 4.25, start_deg: 0.0, end_deg: 180.0}}
  - arc: {{cx: 4.25, cy: 0.0, radius: 8.5, start_deg: 180.0, end_deg: {180 + WALL:.4f}}}
envelope:
  - line: {{x0: 2.6, y0: -2.15, x1: 2.6, y1: 2.9}}
  - line: {{x0: 2.6, y0: 2.9, x1: -2.6, y1: 2.9}}
  - line: {{x0: -2.6, y0: 2.9, x1: -2.6, y1: -2.15}}
"""


def epoch(seed: int, deformed: bool) -> object:
    de = {"crown_settlement": 0.010, "wall_convergence": 0.004, "bulges_per_100m": 10.0,
          "bulge_amplitude": [0.01, 0.02], "bulge_sigma": [0.4, 0.6]} if deformed else {}
    return generate(SynthParams.model_validate({
        "name": "arcs-demo", "scheme": "full", "length": 20.0, "resolution": 0.01,
        "roughness": 0.001, "profile": {"kind": "horseshoe", "width": 8.5, "height": 6.4},
        "cavities": {"ratio_lining": 0.1, "ratio_pavement": 0.0, "max_radius": 0.5},
        "noise": {"ratio_lining": 0.0, "ratio_pavement": 0.0},
        "ancillary": {"track": {"enabled": True, "bed_width": 3.0, "bed_height": 0.2},
                      "walkway": {"enabled": True}, "cables": {"enabled": True, "levels": [1, 3]}},
        "deformation": de, "pose": {"yaw_deg": 30.0, "offset": [512000.0, 5402000.0, 200.0]}}),
        seed)


def main(keep: Path | None) -> None:
    work = Path(keep or tempfile.mkdtemp(prefix="arcs-figures-"))
    work.mkdir(parents=True, exist_ok=True)
    (work / "design.yaml").write_text(DESIGN)
    tables, truths = [], []
    for k in range(2):
        t = epoch(11 + k, deformed=bool(k))
        truths.append(t.truth["deformation"])
        laz = write(work / f"epoch{k}.laz", PointCloud(xyz=t.xyz, attributes={
            "classification": t.classification}))
        if k == 0:   # the scan's own axis (the generator's truth), reused by the later epoch
            (work / "centreline.json").write_text(json.dumps({
                "s": t.truth["centreline"]["chainage"], "centre": t.truth["centreline"]["centre"],
                "curved": False}))
        res = run_sections(SectionsParams(
            input=laz, out=work / f"sections{k}", source="lining", fit="arcs", lining_only=True,
            spacing=0.5,
            design=work / "design.yaml", centreline=work / "centreline.json", overwrite=True))
        tables.append(res["sections"])
        df = pq.read_table(res["sections"]).to_pandas()
        ok = df[df.status == "ok"]
        print(f"epoch {k}: {len(ok)}/{len(df)} stations ok, n_arcs {sorted(set(ok.n_arcs))}, "
              f"RMSE median {1000 * ok.rmse.median():.2f} mm (max {1000 * ok.rmse.max():.2f}), "
              f"span {ok.span.median():.4f} m (truth {truths[k]['span']:.4f}), crown "
              f"{ok.crown.median():.4f} m (truth {truths[k]['crown']:.4f}), median SE span "
              f"{1000 * ok.se_span.median():.3f} mm, crown {1000 * ok.se_crown.median():.3f} mm")
    cmp = compare_epochs(CompareParams(old=tables[0], new=tables[1], out=work / "compare",
                                       fit="arcs"))
    ch = pq.read_table(cmp["table"]).to_pandas()
    ds, dc = truths[1]["span"] - truths[0]["span"], truths[1]["crown"] - truths[0]["crown"]
    far = ch[~ch.reason.str.contains("not compared", na=False)]
    print(f"compare: {len(ch)} stations; d_span median {1000 * far.d_span.median():+.2f} mm "
          f"(truth {1000 * ds:+.2f}), worst {1000 * (far.d_span - ds).abs().max():.2f} mm off; "
          f"d_crown median {1000 * far.d_crown.median():+.2f} mm (truth {1000 * dc:+.2f}), worst "
          f"{1000 * (far.d_crown - dc).abs().max():.2f} mm off (bulges included); "
          f"{cmp['alerts']} alerts, {cmp['angle_alerts']} degree alerts")
    OUT.mkdir(parents=True, exist_ok=True)
    for src, name in ((work / "sections1" / "section_fit.png", "arcs_section.png"),
                      (work / "sections1" / "deviation_map.png", "arcs_deviation.png"),
                      (work / "compare" / "span_crown.png", "arcs_span_crown.png"),
                      (work / "compare" / "angle_change.png", "arcs_change.png")):
        shutil.copyfile(src, OUT / name)
    print("written", [n for n in sorted(p.name for p in OUT.iterdir()) if n.startswith("arcs")])
    if keep is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, help="keep the work folder (clouds, tables) here")
    main(ap.parse_args().keep)
