"""An inspection fits the lining, not the pavement: with a scheme whose clean cloud also keeps
the pavement / track bed (full, dpt), the sections of the cleaned cloud take the lining class only."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq


def test_inspect_sections_fit_the_lining_of_a_scheme_that_keeps_the_pavement(
        small_tunnel, tmp_path):
    from tunnelclean.inspection import inspect_local
    from tunnelclean_schemas.inspect import InspectParams

    r = inspect_local(InspectParams(input=small_tunnel, tunnel="t", epoch="2026-01",
                                    runs=tmp_path / "runs", method="geometric", model="dpt",
                                    tile_length=8.0, section_spacing=2.0, workers=1))
    run = Path(r["run_dir"])
    counts = json.loads((run / "run.json").read_text())
    assert "pavement" in json.dumps(counts)                     # the clean cloud keeps pavement
    df = pq.read_table(run / "sections.parquet").to_pandas()
    clean = df[df["source"] == "clean"]
    assert len(clean) >= 10
    # the lining alone is the generator's circle: every clean section fits it to a centimetre;
    # with the pavement's flat strip in the fit the radius and RMSE are off by decimetres
    radius = json.loads(small_tunnel.with_suffix(".json").read_text())["truth"]["profile_params"]["radius"]
    assert np.all(np.abs(clean["r"] - radius) < 0.01), clean[["station", "r", "rmse", "status"]]
    assert np.median(clean["rmse"]) < 0.01 and (clean["status"] == "ok").mean() > 0.8
