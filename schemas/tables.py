"""pyarrow schemas of every Parquet table tunnelclean writes."""
from __future__ import annotations

import pyarrow as pa

__all__ = ["SECTIONS", "COMPARISON", "EPOCH_CHANGE", "EVALUATION", "conform"]

_f = pa.float64()

#: One row per (station, fit, source): cross-section fit results. Lengths in metres, angles in
#: degrees; x_c / y_c in the section frame (x across, left positive; y up), cx/cy/cz the centre in
#: world coordinates; frame_* the section plane (origin on the centreline, left and up vectors).
SECTIONS = pa.schema([
    ("station", _f), ("ring", pa.int32()), ("fit", pa.string()), ("source", pa.string()),
    ("status", pa.string()), ("n_points", pa.int64()), ("coverage_deg", _f),
    ("x_c", _f), ("y_c", _f), ("se_x_c", _f), ("se_y_c", _f),
    ("cx", _f), ("cy", _f), ("cz", _f),
    ("r", _f), ("se_r", _f), ("a", _f), ("b", _f), ("se_a", _f), ("se_b", _f),
    ("angle_deg", _f), ("se_angle_deg", _f), ("ovalisation", _f),
    ("chi2_red", _f), ("r2", _f), ("rmse", _f),
    ("design_radius", _f), ("dr_design", _f), ("se_dr_design", _f),
    ("frame_ox", _f), ("frame_oy", _f), ("frame_oz", _f),
    ("frame_lx", _f), ("frame_ly", _f), ("frame_lz", _f),
    ("frame_ux", _f), ("frame_uy", _f), ("frame_uz", _f),
    ("thickness", _f), ("input_hash", pa.string()), ("run_id", pa.string()),
])

#: The method's Table 3: the same stations fitted on raw and on cleaned points.
COMPARISON = pa.schema([
    ("station", _f), ("ring", pa.int32()), ("fit", pa.string()),
    ("r_raw", _f), ("r_clean", _f), ("dr", _f), ("se_dr", _f),
    ("x_c_raw", _f), ("y_c_raw", _f), ("x_c_clean", _f), ("y_c_clean", _f), ("centre_shift", _f),
    ("chi2_raw", _f), ("chi2_clean", _f), ("chi2_ratio", _f),
    ("rmse_raw", _f), ("rmse_clean", _f), ("n_raw", pa.int64()), ("n_clean", pa.int64()),
    ("status_raw", pa.string()), ("status_clean", pa.string()),
])

#: Change between two inspection epochs of the same tunnel.
EPOCH_CHANGE = pa.schema([
    ("station", _f), ("ring", pa.int32()), ("fit", pa.string()),
    ("r_old", _f), ("r_new", _f), ("dr", _f), ("se_dr", _f),
    ("dx_c", _f), ("dy_c", _f), ("centre_shift", _f), ("se_centre_shift", _f),
    ("ovalisation_old", _f), ("ovalisation_new", _f), ("dovalisation", _f), ("se_dovalisation", _f),
    ("alert", pa.bool_()), ("reason", pa.string()),
])

#: One row per (cloud, method): segmentation quality against reference labels.
EVALUATION = pa.schema([
    ("cloud", pa.string()), ("method", pa.string()), ("scheme", pa.string()),
    ("oa", _f), ("miou", _f), ("iou", pa.string()), ("noise_precision", _f),
    ("noise_recall", _f), ("confusion", pa.string()), ("wall_s", _f), ("peak_rss_mb", _f),
    ("points", pa.int64()), ("oa_kept_removed", _f), ("miou_kept_removed", _f),
])


def conform(df, schema: pa.Schema) -> pa.Table:
    """A pandas frame as a table of ``schema`` (missing columns null, extra columns refused)."""
    import pandas as pd

    extra = set(df.columns) - set(schema.names)
    if extra:
        raise ValueError(f"columns not in the schema: {sorted(extra)}")
    df = df.reindex(columns=schema.names)
    for f in schema:
        if pa.types.is_integer(f.type):
            df[f.name] = pd.array(df[f.name], dtype="Int64" if f.type == pa.int64() else "Int32")
    return pa.Table.from_pandas(df, schema=schema, preserve_index=False)
