"""pyarrow schemas of every Parquet table tunnelclean writes."""
from __future__ import annotations

import pyarrow as pa

__all__ = ["SECTIONS", "COMPARISON", "EPOCH_CHANGE", "EVALUATION", "DEVIATION", "CLEARANCE",
           "ANGLE_CHANGE", "conform"]

_f = pa.float64()
_fl = pa.list_(pa.float64())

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
    # the reference frame the section was cut in: a hash of its centreline (geometry.frame);
    # two tables compare only when they share it
    ("frame_id", pa.string()),
    # fit == "arcs": the chain of elements counter-clockwise from the +x wall, one list entry
    # per element (x_c, y_c, r above are the crown element's): centres of curvature, radii
    # (inf: a straight line), outward normal angle where each starts (deg), length along the
    # lining (m), normal angles of the joints (deg), all with SEs; (arc_x0, arc_y0) where the
    # chain starts. Every fit: span = greatest width across, crown = up coordinate of the roof's
    # apex (m), each from a local fit where it is (geometry.extremes), NaN where the points do not
    # reach them (never extrapolated); crown_x (across) and span_y_left / span_y_right (heights of
    # the -x and +x walls' measurements) say where they were measured, extremes_at_reference
    # whether one of them is the reference epoch's (sections --levels-from: this section's own
    # extreme lay more than 0.5 m from it, or was not found) rather than its own extreme.
    ("n_arcs", pa.int32()), ("invert", pa.bool_()),
    ("arc_x_c", _fl), ("arc_y_c", _fl), ("arc_r", _fl),
    ("se_arc_x_c", _fl), ("se_arc_y_c", _fl), ("se_arc_r", _fl),
    ("arc_start_deg", _fl), ("arc_length", _fl), ("joint_deg", _fl), ("se_joint_deg", _fl),
    ("arc_x0", _f), ("arc_y0", _f),
    ("span", _f), ("se_span", _f), ("crown", _f), ("se_crown", _f),
    ("crown_x", _f), ("span_y_left", _f), ("span_y_right", _f),
    ("extremes_at_reference", pa.bool_()),
])

#: Per (section, degree): the measured lining's radial distance from the pole (the design's
#: centre, else the section origin), the reference's (design, else the run's median section)
#: and the deviation radius - reference (m, + outward) with the standard error of its median and
#: the points behind it. Angles in degrees counter-clockwise from the +x (left) axis.
DEVIATION = pa.schema([
    ("station", _f), ("ring", pa.int32()), ("source", pa.string()), ("angle_deg", _f),
    ("radius", _f), ("reference", _f), ("deviation", _f), ("se_deviation", _f),
    ("n_points", pa.int64()), ("pole_x", _f), ("pole_y", _f), ("reference_name", pa.string()),
    ("run_id", pa.string()),
])

#: Per section: lining points inside the design's clearance envelope and the least clearance
#: (m, negative inside), with the angle of the nearest point about the pole.
CLEARANCE = pa.schema([
    ("station", _f), ("ring", pa.int32()), ("source", pa.string()), ("n_points", pa.int64()),
    ("n_inside", pa.int64()), ("min_clearance", _f), ("angle_min_deg", _f),
    ("run_id", pa.string()),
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
    ("span_old", _f), ("span_new", _f), ("d_span", _f), ("se_d_span", _f),
    ("crown_old", _f), ("crown_new", _f), ("d_crown", _f), ("se_d_crown", _f),
    # where the two epochs measured a wall or the crown at positions more than
    # geometry.extremes.POSITION_TOLERANCE apart (own extremes of a nearly straight wall), the change is
    # the positions', not the tunnel's: d_span / d_crown are NaN and this says why
    ("span_crown_note", pa.string()),
    ("alert", pa.bool_()), ("reason", pa.string()),
])

#: Per (station, degree): change of the lining's radial distance from the pole between two
#: epochs (m, + outward), with its combined standard error and the alert rule of the radius;
#: ``compared`` False where the epochs see the degree too differently to alert (its points).
ANGLE_CHANGE = pa.schema([
    ("station", _f), ("ring", pa.int32()), ("angle_deg", _f), ("radius_old", _f),
    ("radius_new", _f), ("change", _f), ("se_change", _f), ("n_old", pa.int64()),
    ("n_new", pa.int64()), ("compared", pa.bool_()), ("alert", pa.bool_()),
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
        elif pa.types.is_list(f.type) or pa.types.is_boolean(f.type):
            col = df[f.name].astype(object)     # an all-missing column arrives as float NaN
            df[f.name] = col.where(col.map(lambda v: v is not None and not (
                isinstance(v, float) and v != v)), None)
    return pa.Table.from_pandas(df, schema=schema, preserve_index=False)
