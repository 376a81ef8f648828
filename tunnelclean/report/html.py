"""The inspection report as one self-contained HTML page (``report.html`` in a run folder) and
the tunnel's index of epochs (``runs/<tunnel>/index.html``).

Both open offline from a file: plotly.js is embedded once, the point clouds travel as float32
typed arrays, the PNG figures as data URIs; outputs (LAZ, Parquet) are relative links into the
run folder. Each page is written under a temporary name and renamed into place."""
from __future__ import annotations

import base64
import datetime as dt
import html
import json
import logging
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

import numpy as np

from tunnelclean.defaults import DEFAULT_REPORT_POINTS
from tunnelclean.errors import InputFileError, MissingFileError
from tunnelclean.io.common import atomic_path, strict_json
from tunnelclean.report.markdown import change_figures, max_dr_text

__all__ = ["REPORT_NAME", "INDEX_NAME", "DEFAULT_REPORT_POINTS", "PNG_FIGURES", "CloudSample",
           "sample_cloud", "tunnel_frame", "sections_headline", "sections_text", "primary_fit",
           "report_html", "write_report", "tunnel_index_html", "write_tunnel_index"]

log = logging.getLogger(__name__)

REPORT_NAME = "report.html"
INDEX_NAME = "index.html"

#: The PNG figures of a run folder the report shows, in order: path in the run folder, caption.
PNG_FIGURES = (
    ("section_fit.png", "One cross-section of the cleaned and the raw cloud with their fits "
                        "(legend), and the residuals of the upper layer's fit by angle."),
    ("along_chainage.png", "Fits along the tunnel: radius and centre with 1-sigma bars, raw "
                           "and cleaned (x: poor fit)."),
    ("deviation_map.png", "The lining unrolled: radial deviation by chainage and angle "
                          "(red outward, blue inward)."),
    ("span_crown.png", "Span and crown of the arcs fits along the tunnel."),
    ("comparison/epoch_change.png", "Change since the previous epoch: radius change and "
                                    "centre shift per station, alerts in red."),
    ("comparison/span_crown.png", "Span and crown of both epochs and their change."),
    ("comparison/angle_change.png", "Radial change between the epochs per degree "
                                    "(+ outward)."),
)

_CSS = """
body{font:14px/1.45 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;color:#222;margin:0;
background:#fafafa}
header{background:#1f3b57;color:#fff;padding:14px 24px}header h1{margin:0;font-size:22px}
header nav a{color:#cfe3ff;margin-right:16px}
main{padding:8px 24px 32px;max-width:1500px}section{margin-top:22px}
h2{font-size:18px;border-bottom:1px solid #ccc;padding-bottom:3px}
table{border-collapse:collapse;background:#fff}td,th{border:1px solid #ddd;padding:3px 8px;
text-align:left;vertical-align:top}th{background:#eef2f6}td.num{text-align:right;
font-variant-numeric:tabular-nums}
table.facts th{width:200px}tr.alert td{background:#fde0dc;color:#8a1c12;font-weight:600}
.status-ok{color:#1a7f37;font-weight:600}.status-suspect{color:#b3261e;font-weight:700}
.pair{display:grid;grid-template-columns:1fr 1fr;gap:12px}
.plot{background:#fff;border:1px solid #ddd;margin:0}.plot figcaption,figure figcaption{
padding:4px 8px;color:#555;font-size:13px}
figure.png{background:#fff;border:1px solid #ddd;margin:12px 0;display:inline-block;
max-width:100%}figure.png img{max-width:100%;display:block}
.swatch{display:inline-block;width:12px;height:12px;border-radius:2px;margin-right:6px;
vertical-align:-1px}
.nowrap{white-space:nowrap}.note{color:#555}code{background:#eef2f6;padding:0 3px;border-radius:3px}
.scroll{max-height:520px;overflow:auto;display:inline-block}
@media (max-width:1000px){.pair{grid-template-columns:1fr}}
"""

#: plotly figure options: no logo, fills its box
_CONFIG = {"displaylogo": False, "responsive": True}
#: run after a figure is drawn: marks it (``data-ready``) for the page's scripts and tests
_READY = "document.getElementById('{plot_id}').dataset.ready = '1';"

# the raw view's points are the class view's, trace after trace (drawn before it in the page):
# each point's coordinates travel once
_RAW_POINTS = """
var src = document.getElementById('{classes}'), gd = document.getElementById('{plot_id}');
function floats(a) {
  if (ArrayBuffer.isView(a) || Array.isArray(a)) return Float32Array.from(a);
  var s = atob(a.bdata), b = new Uint8Array(s.length);
  for (var i = 0; i < s.length; i++) b[i] = s.charCodeAt(i);
  return a.dtype === 'f8' ? Float32Array.from(new Float64Array(b.buffer))
                          : new Float32Array(b.buffer);
}
var xyz = ['x', 'y', 'z'].map(function (k) {
  var parts = src.data.map(function (t) { return floats(t[k]); });
  var out = new Float32Array(parts.reduce(function (n, p) { return n + p.length; }, 0));
  parts.reduce(function (at, p) { out.set(p, at); return at + p.length; }, 0);
  return out;
});
return Plotly.restyle(gd, {x: [xyz[0]], y: [xyz[1]], z: [xyz[2]]}, [0]);
"""

# the two 3D views follow each other's camera, so the same viewpoint shows raw and classes
_SYNC_CAMERAS = """
window.addEventListener('load', function () {
  var views = [document.getElementById('fig-cloud-raw'),
               document.getElementById('fig-cloud-clean')];
  if (!views[0] || !views[1] || !views[0].on || !views[1].on) return;
  var busy = false;
  views.forEach(function (src, i) {
    var dst = views[1 - i];
    src.on('plotly_relayout', function (ev) {
      var moved = Object.keys(ev || {}).some(function (k) {
        return k.indexOf('scene.camera') === 0; });
      var cam = moved && (ev['scene.camera'] || (src.layout.scene || {}).camera);
      if (busy || !cam) return;
      busy = true;
      Plotly.relayout(dst, {'scene.camera': JSON.parse(JSON.stringify(cam))}).then(
        function () { busy = false; }, function () { busy = false; });
    });
  });
});
"""


def _class_colour(name: str) -> str:
    from tunnelclean.report.plots import CLASS_COLOURS

    return CLASS_COLOURS.get(name, "#7F3C8D")


# -- the clouds --------------------------------------------------------------------------------


@dataclass
class CloudSample:
    """A uniform random subset of a cloud's points for the 3D views: coordinates relative to
    ``origin`` (float32, metres), LAS class codes, and a grey level (0-255) of what the scanner
    recorded (``shade_of``: colour, intensity, or height where the file has neither)."""

    xyz: np.ndarray
    codes: np.ndarray
    shade: np.ndarray
    shade_of: str
    origin: np.ndarray
    total: int


def _grey(values: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(values, [1, 99]) if len(values) else (0.0, 1.0)
    if not hi > lo:
        hi = lo + 1.0
    return np.rint(255 * np.clip((values - lo) / (hi - lo), 0, 1)).astype(np.uint8)


def sample_cloud(path: str | Path, max_points: int = DEFAULT_REPORT_POINTS, seed: int = 0,
                 chunk_size: int = 2_000_000) -> CloudSample:
    """At most ``max_points`` points of a labelled cloud, drawn uniformly without replacement
    in one streamed pass (memory: the sample plus one chunk): each point gets a random key and
    the smallest keys are kept, so the sample does not depend on ``chunk_size``."""
    from tunnelclean.io import iter_chunks

    path = Path(path)
    if not path.is_file():
        raise MissingFileError(path, "no such cloud for the report's 3D view",
                               "re-run the outputs stage, or point the report at a run folder")
    if max_points < 1:
        raise ValueError(f"max_points must be at least 1, not {max_points}")
    rng = np.random.default_rng(seed)
    pool: dict[str, np.ndarray] | None = None
    thresh = np.inf
    total = 0
    origin = np.zeros(3)
    for chunk in iter_chunks(path, chunk_size=chunk_size, dtype=np.float32):
        n = len(chunk)
        origin = np.asarray(chunk.origin, dtype=np.float64)
        attrs = chunk.attributes
        if "classification" not in attrs:
            raise InputFileError(path, "has no classification; the report's class view needs "
                                 "the labelled cloud of an inspection run")
        keys = rng.random(n)
        sel = np.flatnonzero(keys < thresh)
        part = {"key": keys[sel], "index": total + sel, "xyz": np.asarray(chunk.xyz)[sel],
                "code": np.asarray(attrs["classification"])[sel].astype(np.uint8)}
        if all(c in attrs for c in ("red", "green", "blue")):
            rgb = [np.asarray(attrs[c])[sel].astype(np.float32) for c in ("red", "green", "blue")]
            part["colour"] = 0.299 * rgb[0] + 0.587 * rgb[1] + 0.114 * rgb[2]
        if "intensity" in attrs:
            part["intensity"] = np.asarray(attrs["intensity"])[sel].astype(np.float32)
        total += n
        pool = part if pool is None else {k: np.concatenate([pool[k], part[k]]) for k in part}
        if len(pool["key"]) > max_points:
            keep = np.argpartition(pool["key"], max_points - 1)[:max_points]
            pool = {k: v[keep] for k, v in pool.items()}
        if len(pool["key"]) == max_points:
            thresh = float(pool["key"].max())
    order = np.argsort(pool["index"], kind="stable")       # input order
    pool = {k: v[order] for k, v in pool.items()}
    shade_of, values = "height", pool["xyz"][:, 2]
    for name in ("colour", "intensity"):
        v = pool.get(name)
        if v is not None and len(v) and np.ptp(v) > 0:
            shade_of, values = name, v
            break
    return CloudSample(xyz=pool["xyz"].astype(np.float32), codes=pool["code"],
                       shade=_grey(values.astype(np.float64)), shade_of=shade_of,
                       origin=origin, total=total)


#: The 3D views draw the tunnel's length at most this many times its width: a long tunnel drawn
#: to scale is a thin line across the canvas (the chainage ticks keep the true metres).
_MAX_LENGTH_RATIO = 3.0
#: Marker sizes (pixels) of the class view: the removed points drawn larger, over the kept ones.
_KEPT_SIZE, _REMOVED_SIZE = 1.2, 2.6


def _pale(colour: str, white: float = 0.68) -> str:
    """``colour`` (``#rrggbb``) mixed with ``white`` parts of white: the kept classes' tint."""
    rgb = [int(colour[i:i + 2], 16) for i in (1, 3, 5)]
    return "#" + "".join(f"{round(c + white * (255 - c)):02x}" for c in rgb)


def _run_centreline(run: Path):
    """The centreline a run folder's sections were cut along (``centreline.json``), or None
    where it has none that reads: the 3D views then take the sample's own axis."""
    from tunnelclean.errors import TunnelcleanError
    from tunnelclean.geometry.axis import Centreline

    path = run / "centreline.json"
    if not path.is_file():
        return None
    try:
        return Centreline.from_dict(json.loads(path.read_text()))
    except (OSError, ValueError, KeyError, TypeError, TunnelcleanError) as exc:
        log.warning("%s: not a readable centreline (%s); the report's 3D views take the "
                    "sample's principal axis instead", path, exc)
        return None


def tunnel_frame(sample: CloudSample, keep_codes: Iterable[int], centreline=None):
    """The sample in the tunnel's own frame, (n, 3) float32 metres: chainage along the tunnel,
    across it (left of the chainage +) and height, and a few words on the axis used. The axis is
    ``centreline`` where given (a :class:`~tunnelclean.geometry.axis.Centreline` in world
    coordinates: chainage and offsets are the sections'), else the principal axis of the kept
    points, chainage from their first end, across and height from their profile's middle."""
    xyz = sample.xyz.astype(np.float64)
    if centreline is not None:
        local = centreline.to_local(xyz + sample.origin)
        return local.astype(np.float32), "the sections' centreline"
    kept = np.isin(sample.codes, sorted({int(c) for c in keep_codes}))
    ref = xyz[kept] if kept.sum() >= 10 else xyz
    if len(ref) < 3:
        return xyz.astype(np.float32), "the file's axes"
    centre = np.median(ref, axis=0)
    axis = np.linalg.eigh(np.cov((ref - centre).T))[1][:, -1]
    if axis[np.argmax(np.abs(axis[:2]))] < 0:      # a fixed sign: the same scan, the same view
        axis = -axis
    left = np.cross([0.0, 0.0, 1.0], axis)
    if np.linalg.norm(left) < 1e-6:                # vertical: no tunnel to look along
        axis, left = np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    left /= np.linalg.norm(left)
    local = (xyz - centre) @ np.stack([axis, left, np.cross(axis, left)]).T
    ref_local = local[kept] if kept.sum() >= 10 else local
    lo, hi = np.percentile(ref_local, [1, 99], axis=0)
    local -= [ref_local[:, 0].min(), (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2]
    return local.astype(np.float32), "the principal axis of the kept points"


def _cameras(ratio: np.ndarray, canvas: float = 1.25) -> dict[str, dict]:
    """Named cameras of a scene box ``ratio`` (plotly's aspect ratio: the box spans
    ``-ratio / 2 .. ratio / 2`` in camera coordinates, seen in a 45 degree field of view on a
    canvas ``canvas`` times wider than high), each far enough for the whole box to fit: from
    before the first end looking along the tunnel, from the side, from above."""
    half = np.asarray(ratio, dtype=float) / 2
    fit = 1.15 / np.tan(np.pi / 8)                 # distance per half-extent, with a margin

    def dist(wide: float, high: float) -> float:
        return fit * max(wide / canvas, high)

    along, side, top = dist(half[1], half[2]), dist(half[0], half[2]), dist(half[0], half[1])
    up = dict(x=0, y=0, z=1)
    return {
        "along the tunnel": dict(eye=dict(x=-(half[0] + along), y=-0.12 * along, z=0.12 * along),
                                 center=dict(x=0, y=0, z=0), up=up),
        "from the side": dict(eye=dict(x=0, y=-(half[1] + side), z=0.25 * side),
                              center=dict(x=0, y=0, z=0), up=up),
        "from above": dict(eye=dict(x=0, y=0, z=half[2] + top), center=dict(x=0, y=0, z=0),
                           up=dict(x=0, y=1, z=0)),
    }


def _scene(local: np.ndarray) -> tuple[dict, list]:
    """The 3D views' scene of points in the tunnel's frame (chainage, across, height): a box
    around 99.8 % of them with the length drawn at most ``_MAX_LENGTH_RATIO`` widths, few ticks,
    the camera looking along the tunnel; and the buttons that switch the camera."""
    if len(local):
        lo, hi = np.percentile(local, [0.1, 99.9], axis=0)
    else:
        lo, hi = np.zeros(3), np.ones(3)
    pad = np.maximum(0.03 * (hi - lo), 0.1)
    lo, hi = lo - pad, hi + pad
    span = hi - lo
    width = max(span[1], span[2])
    ratio = np.array([min(span[0] / width, _MAX_LENGTH_RATIO), span[1] / width, span[2] / width])
    cams = _cameras(ratio)
    axes = {}
    for a, title, (l_, h_), n in zip("xyz", ("chainage (m)", "across (m)", "height (m)"),
                                     zip(lo, hi), (7, 5, 5)):
        axes[f"{a}axis"] = dict(title=dict(text=title), range=[float(l_), float(h_)], nticks=n,
                                tickfont=dict(size=10), showspikes=False)
    scene = dict(aspectmode="manual", aspectratio=dict(zip("xyz", ratio.round(4).tolist())),
                 camera=cams["along the tunnel"], bgcolor="#ffffff", **axes)
    buttons = [dict(label=name, method="relayout", args=[{"scene.camera": cam}])
               for name, cam in cams.items()]
    menu = dict(type="buttons", direction="left", x=1.0, xanchor="right", y=0.0,
                yanchor="bottom", pad=dict(r=4, b=4), showactive=False, buttons=buttons,
                font=dict(size=11), bgcolor="#f4f6f8")
    return scene, [menu]


def _cloud_figures(sample: CloudSample, class_names: dict[int, str], keep_codes: set[int],
                   centreline=None):
    """The class view (every class one trace, toggled from the legend: the removed classes in
    strong colours, drawn larger over the kept classes in pale tints) and the raw view (grey
    levels of what was scanned) of one sample, both in the tunnel's frame (:func:`tunnel_frame`)
    with the camera looking along the tunnel; the class view with the removed classes switched
    off is the cleaned cloud."""
    import plotly.graph_objects as go

    local, _ = tunnel_frame(sample, keep_codes, centreline)
    scene, menus = _scene(local)
    layout = dict(template="plotly_white", height=560, margin=dict(l=0, r=0, t=36, b=0),
                  scene=scene, updatemenus=menus, uirevision="cloud")
    x, y, z = local[:, 0], local[:, 1], local[:, 2]
    classes = go.Figure()
    kept = np.isin(sample.codes, sorted(keep_codes))
    for code in np.unique(sample.codes).tolist():
        m = sample.codes == code
        name = class_names.get(code, f"class {code}")
        keeps = code in keep_codes
        colour = _class_colour(name)
        classes.add_trace(go.Scatter3d(
            x=x[m], y=y[m], z=z[m], mode="markers", hoverinfo="skip",
            name=f"{name} ({code}): {int(m.sum()):,} {'kept' if keeps else 'removed'}",
            legendgroup="kept" if keeps else "removed", legendrank=2 if keeps else 1,
            legendgrouptitle=dict(text="kept (pale)" if keeps else "removed by the run"),
            meta=dict(code=code, kept=keeps),
            marker=dict(size=_KEPT_SIZE if keeps else _REMOVED_SIZE,
                        color=_pale(colour) if keeps else colour)))
    removed = int((~kept).sum())
    classes.update_layout(
        title=dict(text=f"removed: {removed:,} of {len(local):,} sampled points",
                   font=dict(size=14)),
        showlegend=True, legend=dict(x=0.01, xanchor="left", y=0.98, yanchor="top",
                                     bgcolor="rgba(255,255,255,0.75)", itemsizing="constant",
                                     groupclick="toggleitem"), **layout)
    # no coordinates of its own: in the page it takes the class traces' (_RAW_POINTS), so its
    # grey levels go in their order, class by class
    order = np.argsort(sample.codes, kind="stable")
    raw = go.Figure(go.Scatter3d(
        x=[], y=[], z=[], mode="markers", name="raw", hoverinfo="skip",
        meta=dict(points_of="classes"),
        marker=dict(size=1.5, color=sample.shade[order], cmin=0, cmax=255,
                    colorscale=[[0, "#1a1a1a"], [1, "#c8c8c8"]])))
    raw.update_layout(title=dict(text=f"raw: {len(local):,} of {sample.total:,} points "
                                      f"(grey: {sample.shade_of})", font=dict(size=14)),
                      **layout)
    return classes, raw


def _figure_html(fig, div_id: str, post: Iterable[str] = ()) -> str:
    """A plotly figure as a ``div`` (plotly.js comes once, from the page's head); ``post``:
    scripts run in turn once it is drawn (one that returns a promise is waited for), before it
    is marked ready."""
    return fig.to_html(full_html=False, include_plotlyjs=False, div_id=div_id, config=_CONFIG,
                       post_script=[*post, _READY], default_height=fig.layout.height or 450)


# -- tables and facts --------------------------------------------------------------------------


def _e(value) -> str:
    return html.escape(str(value), quote=True)


def _href(target: Path, base: Path) -> str:
    return quote(Path(os.path.relpath(target, base)).as_posix())


def _read_parquet(path: Path):
    import pyarrow.parquet as pq

    if not path.is_file():
        raise MissingFileError(path, "no such table for the report")
    try:
        return pq.read_table(path).to_pandas()
    except Exception as exc:  # pyarrow raises several unrelated types for damaged files
        raise InputFileError(path, f"cannot be read as Parquet ({exc})",
                             "re-run the stage that wrote it") from exc


def _mm(v, se=None) -> str:
    if v is None or not np.isfinite(v):
        return ""
    text = f"{round(1000 * v, 1) + 0.0:+.1f}"          # + 0.0: no "-0.0"
    return text + (f" ± {1000 * se:.1f}" if se is not None and np.isfinite(se) else "")


def _stations_text(chainages: list) -> str:
    if not chainages:
        return "none"
    shown = ", ".join(f"{c:.1f}" for c in chainages[:40])
    more = f" ... ({len(chainages)} in all)" if len(chainages) > 40 else ""
    return f"{shown} m{more}"


def _facts(record: dict, sec, run: Path) -> str:
    qa = record.get("qa") or {}
    meth = record.get("method") or {}
    rows = [("tunnel / epoch", f"{_e(record['tunnel'])} / {_e(record['epoch'])}"),
            ("run", _e(record["run_id"])),
            ("scan", f"<code>{_e(record['input'])}</code>"),
            ("scan sha256", f"<code>{_e(record.get('input_sha256', ''))}</code>"),
            ("points", f"{record.get('points', 0):,}"),
            ("method / model", _e(" / ".join(str(v) for v in (meth.get("method"),
                                                               meth.get("model")) if v))),
            ("model details", _e(", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                           for k, v in meth.items()
                                           if k not in ("method", "model")))) if len(meth) > 2
            else None]
    if qa:
        status = qa.get("status", "?")
        rows.append(("guard (QA)", f"<span class='status-{_e(status)}' id='qa-status'>"
                                   f"{_e(status)}</span>"
                     + (f": {_e('; '.join(qa['reasons']))}" if qa.get("reasons") else "")))
        if "surface_removed" in qa:
            rows.append(("surface removed", f"{100 * qa['surface_removed']:.1f} %, "
                                            f"{qa.get('stations_flagged', 0)} of "
                                            f"{qa.get('stations_judged', 0)} stations flagged"))
        rows.append(("suspect stations", f"<span id='suspect-stations'>"
                                         f"{_e(_stations_text(qa.get('suspect_stations') or []))}"
                                         "</span>"))
    else:
        rows.append(("guard (QA)", "not run"))
    head = sections_headline(sec, primary_fit(record))
    unusable = head["stations"] and not head["ok"]
    rows.append(("sections", f"<span id='sections-head' class='{'status-suspect' if unusable else ''}'>"
                 f"{_e(sections_text(head))}</span>"
                 + (f"; radius median {head['r_median_m']:.4f} m" if head["r_median_m"] else "")
                 + (f", span {head['span_median_m']:.4f} m" if head["span_median_m"] else "")
                 + (f", crown {head['crown_median_m']:.4f} m" if head["crown_median_m"] else "")))
    frame = record.get("frame")
    if frame:
        rows.append(("reference frame", f"{_e(frame.get('source', ''))} "
                     f"(frame <code>{_e(frame.get('frame_id', ''))}</code>)"))
    if record.get("sections_fit_reason"):
        rows.append(("fit chosen", _e(record["sections_fit_reason"])))
    cmp = record.get("comparison")
    if cmp:
        prev = Path(cmp.get("previous_run", ""))
        link = (f" (<a href='{_href(prev / REPORT_NAME, run)}'>its report</a>)"
                if (prev / REPORT_NAME).is_file() else "")
        figures = change_figures(cmp)
        rows.append(("compared with", f"epoch {_e(cmp.get('previous_epoch'))}{link}: "
                     f"<b>{int(cmp.get('alerts', 0))} alert(s)</b> over {cmp.get('stations')} "
                     f"stations, {max_dr_text(cmp)}" + (f"; {_e(figures)}" if figures else "")))
    else:
        rows.append(("compared with", "no earlier epoch of this tunnel"))
    p = record.get("params") or {}
    rows.append(("parameters", _e(", ".join(f"{k} {p[k]}" for k in (
        "section_spacing", "section_thickness", "fit", "n_arcs", "alert_threshold", "voxel",
        "tile_length", "design", "design_radius") if p.get(k) is not None))))
    if record.get("timings_s"):
        rows.append(("stage times", _e(", ".join(f"{k} {v:.1f} s"
                                                 for k, v in record["timings_s"].items()))))
    rows.append(("code version", _e(record.get("code_version", ""))))
    body = "".join(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in filter(None, rows))
    return f"<table class='facts' id='facts'>{body}</table>"


def _class_table(record: dict, class_names: dict[int, str], keep_codes: set[int]) -> str:
    counts = record.get("counts_by_class") or {}
    total = sum(counts.values()) or 1
    code_of = {v: k for k, v in class_names.items()}
    rows = []
    for name, n in counts.items():
        code = code_of.get(name)
        kept = "kept" if code in keep_codes else "removed"
        rows.append(f"<tr data-class='{_e(name)}'><td><span class='swatch' style='background:"
                    f"{_class_colour(name)}'></span>{_e(name)}</td><td class='num'>"
                    f"{'' if code is None else code}</td><td class='num'>{n:,}</td><td "
                    f"class='num'>{100 * n / total:.2f} %</td><td>{kept}</td></tr>")
    return ("<table id='class-counts'><tr><th>class</th><th>LAS code</th><th>points</th>"
            f"<th>share</th><th>in the cleaned cloud</th></tr>{''.join(rows)}</table>")


def _change_table(change, threshold: float | None) -> str:
    import pandas as pd

    arcs = "d_span" in change and np.isfinite(change.d_span.to_numpy(dtype=float)).any()
    head = ["station (m)", "ring", "dr (mm)", "centre shift (mm)"]
    head += ["d span (mm)", "d crown (mm)"] if arcs else []
    head += ["alert", "reason"]
    rows = []
    for r in change.sort_values("station").itertuples(index=False):
        ring = "" if pd.isna(r.ring) else int(r.ring)
        cells = [f"{r.station + 0.0:.2f}", ring, _mm(r.dr, r.se_dr),
                 _mm(r.centre_shift, r.se_centre_shift).lstrip("+")]
        if arcs:
            cells += [_mm(r.d_span, r.se_d_span), _mm(r.d_crown, r.se_d_crown)]
        alert = bool(r.alert)
        cells += ["ALERT" if alert else "", _e(r.reason or "")]
        tds = "".join(f"<td class='num'>{c}</td>" for c in cells[:-2]) + \
            "".join(f"<td>{c}</td>" for c in cells[-2:])
        cls = " class='alert'" if alert else ""
        rows.append(f"<tr{cls} data-station='{r.station:.3f}'>{tds}</tr>")
    thr = f" at threshold {1000 * threshold:.1f} mm" if threshold else ""
    n_alert = int(change.alert.astype(bool).sum())
    return (f"<p><b id='alert-count'>{n_alert}</b> alert(s) over {len(change)} stations{thr}; "
            "alert rows are highlighted.</p><div class='scroll'><table id='epoch-change'><tr>"
            + "".join(f"<th>{h}</th>" for h in head) + "</tr>" + "".join(rows)
            + "</table></div>")


def _size(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e6 else f"{n / 1e3:.1f} kB"


def _outputs(run: Path, record: dict) -> str:
    items = []
    for kind, name in (record.get("outputs") or {}).items():
        p = run / name
        if p.exists():
            items.append((f"{kind} cloud", p))
    for p in sorted(run.glob("*.parquet")) + sorted((run / "comparison").glob("*.parquet")):
        items.append(("table", p))
    for name in ("run.json", "report.md", "table3.md", "centreline.json"):
        if (run / name).exists():
            items.append(("record", run / name))
    # run.json is written again when the run completes, after this page: no size that would be
    # the running record's
    lis = "".join(f"<li>{_e(kind)}: <a href='{_href(p, run)}'>{_e(p.relative_to(run).as_posix())}"
                  f"</a>{'' if p.name == 'run.json' else f' ({_size(p.stat().st_size)})'}</li>"
                  for kind, p in items)
    return f"<ul id='outputs'>{lis}</ul>"


# -- chainage plots ----------------------------------------------------------------------------


def sections_headline(sec, fit: str) -> dict:
    """Stations, good and poor fits, and medians of radius, span and crown (m) of one sections
    table's cleaned cloud (its first source where it has no ``clean`` rows) and one fit
    (``both``: the circle). The one count the console, run.json and both reports show."""
    fit = "circle" if fit == "both" else fit
    sources = list(dict.fromkeys(sec.source)) if "source" in sec else []
    source = "clean" if "clean" in sources else (sources[0] if sources else "")
    g = sec[(sec.source == source) & (sec.fit == fit)] if sources else sec.iloc[:0]
    ok = g[g.status == "ok"]

    def median(col):
        v = ok[col].dropna() if col in ok else ok.iloc[:0]
        return float(v.median()) if len(v) else None

    return {"source": source, "fit": fit, "stations": int(len(g)), "ok": int(len(ok)),
            "poor": int((g.status == "poor_fit").sum()), "r_median_m": median("r"),
            "span_median_m": median("span"), "crown_median_m": median("crown")}


def sections_text(head: dict) -> str:
    """One line of a sections headline: stations, good / poor fits, and "no usable fit"."""
    text = (f"{head['stations']:,} stations of the {head['source']} cloud, {head['ok']:,} good "
            f"and {head.get('poor', 0):,} poor {head['fit']} fits")
    if head["stations"] and not head["ok"]:
        text += ": no fit is usable"
    return text


def primary_fit(record: dict) -> str:
    """The fit a run's sections were judged by: the one its sections chose, else its parameter
    (``both``: the circle)."""
    fit = record.get("sections_fit") or (record.get("params") or {}).get("fit", "circle")
    return "circle" if fit in ("both", "auto") else fit


def _along(sec, fit: str, source: str | None):
    g = sec[(sec.fit == fit) & sec.status.isin(["ok", "poor_fit"])]
    if source is not None:
        g = g[g.source == source]
    return g.sort_values("station")


def _chainage_figure(sec, prev, change, record: dict):
    """Radius (and span, crown for arcs fits) along the chainage: this epoch's cleaned and raw
    fits, the previous epoch's cleaned fits, and the change with its alerts."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    fit = primary_fit(record)
    cmp = record.get("comparison") or {}
    src = cmp.get("source") or ("clean" if "clean" in set(sec.source) else None)
    this = {s: _along(sec, fit, s) for s in dict.fromkeys(sec.source)}
    before = _along(prev, fit, src if src in set(prev.source) else None) \
        if prev is not None else None
    panels = [("r", "se_r", "crown element radius (m)" if fit == "arcs" else "radius (m)"),
              ("span", "se_span", "span (m)"), ("crown", "se_crown", "crown height (m)")]
    panels = [p for p in panels if any(p[0] in g and np.isfinite(g[p[0]].to_numpy(float)).any()
                                       for g in this.values())]
    n = len(panels) + (change is not None)
    fig = make_subplots(rows=max(n, 1), cols=1, shared_xaxes=True, vertical_spacing=0.06)
    epoch = record["epoch"]
    styles = {"clean": dict(color="#1f77b4"), "raw": dict(color="#9a9a9a")}
    for k, (col, se, label) in enumerate(panels, start=1):
        for s, g in this.items():
            fig.add_trace(go.Scatter(
                x=g.station, y=g[col], error_y=dict(type="data", array=g[se], thickness=1),
                mode="lines+markers", marker=dict(size=4), line=dict(width=1, **styles.get(s, {})),
                name=f"{epoch} {s}", legendgroup=f"{epoch} {s}", showlegend=k == 1,
                visible=True if s == src or src is None else "legendonly"), row=k, col=1)
        if before is not None and len(before):
            fig.add_trace(go.Scatter(
                x=before.station, y=before[col], mode="lines+markers",
                error_y=dict(type="data", array=before[se], thickness=1),
                marker=dict(size=4, symbol="square"), line=dict(width=1, dash="dash",
                                                                color="#ff7f0e"),
                name=f"{cmp.get('previous_epoch', 'previous')} {src or ''}".strip(),
                legendgroup="previous", showlegend=k == 1), row=k, col=1)
        for s, g in this.items():
            poor = g[g.status == "poor_fit"]
            if len(poor) and (s == src or src is None):
                fig.add_trace(go.Scatter(
                    x=poor.station, y=poor[col], mode="markers", name=f"{epoch} {s}: poor fit",
                    marker=dict(size=9, symbol="circle-open", color="#d62728", line=dict(width=2)),
                    legendgroup=f"{epoch} {s} poor", showlegend=k == 1), row=k, col=1)
        if col == "r" and "design_radius" in sec and sec.design_radius.notna().any():
            fig.add_hline(y=float(sec.design_radius.dropna().iloc[0]), line_dash="dot",
                          line_color="#333", row=k, col=1)
        fig.update_yaxes(title_text=label, row=k, col=1)
    if change is not None:
        c = change.sort_values("station")
        al = c.alert.astype(bool).to_numpy()
        series = [] if fit == "arcs" else [("dr", "se_dr", "radius change")]
        series += [(c_, se_, label) for c_, se_, label in
                   (("d_span", "se_d_span", "span change"), ("d_crown", "se_d_crown", "crown change"))
                   if c_ in c and np.isfinite(c[c_].to_numpy(float)).any()]
        for col, se, label in series:
            fig.add_trace(go.Scatter(x=c.station, y=1000 * c[col], mode="markers",
                                     error_y=dict(type="data", array=1000 * c[se], thickness=1),
                                     marker=dict(size=5), name=label), row=n, col=1)
            if al.any():
                fig.add_trace(go.Scatter(x=c.station[al], y=1000 * c[col][al], mode="markers",
                                         marker=dict(size=9, color="#d62728", symbol="x"),
                                         name=f"alert ({label})"), row=n, col=1)
        thr = (record.get("params") or {}).get("alert_threshold")
        if thr:
            for sign in (1, -1):
                fig.add_hline(y=sign * 1000 * thr, line_dash="dash", line_color="#d62728",
                              row=n, col=1)
        fig.update_yaxes(title_text=f"change since {cmp.get('previous_epoch', '')} (mm)",
                         row=n, col=1)
    fig.update_xaxes(title_text="chainage (m)", row=max(n, 1), col=1)
    fig.update_layout(template="plotly_white", height=260 * max(n, 1) + 80,
                      margin=dict(l=70, r=20, t=30, b=50), legend=dict(orientation="h", y=1.06))
    return fig


# -- the page ----------------------------------------------------------------------------------


def _png_id(name: str) -> str:
    return "png-" + name.removesuffix(".png").replace("/", "-")


def _png_figures(run: Path) -> str:
    parts = []
    for name, caption in PNG_FIGURES:
        p = run / name
        if not p.is_file():
            continue
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        parts.append(f"<figure class='png' id='{_png_id(name)}'><img alt='{_e(name)}' "
                     f"src='data:image/png;base64,{data}'><figcaption><a href='{_href(p, run)}'>"
                     f"{_e(name)}</a>: {_e(caption)}</figcaption></figure>")
    return "\n".join(parts) or "<p class='note'>no figures in this run folder</p>"


def report_html(run_dir: str | Path, record: dict, class_names: dict[int, str],
                keep_codes: Iterable[int], max_points: int = DEFAULT_REPORT_POINTS,
                seed: int = 0) -> str:
    """The report page of one inspection run folder (its run record ``record``; LAS class code
    -> name in ``class_names``; ``keep_codes``: the classes of the cleaned cloud)."""
    import plotly.offline

    run = Path(run_dir)
    keep = {int(c) for c in keep_codes}
    class_names = {int(k): v for k, v in class_names.items()}
    sec = _read_parquet(run / record.get("sections", "sections.parquet"))
    cmp = record.get("comparison")
    prev = change = None
    if cmp:
        change = _read_parquet(run / "comparison" / "epoch_change.parquet")
        prev_sec = Path(cmp.get("previous_run", "")) / "sections.parquet"
        prev = _read_parquet(prev_sec) if prev_sec.is_file() else None
    name = (record.get("outputs") or {}).get("labelled")
    if name is None:
        raise InputFileError(run / "run.json", "lists no labelled output; the report's 3D views "
                             "draw the labelled cloud", "run the outputs stage with it")
    labelled = run / name
    sample = sample_cloud(labelled, max_points, seed=seed)
    centreline = _run_centreline(run)
    class_fig, raw_fig = _cloud_figures(sample, class_names, keep, centreline)
    frame = ("chainage, across (left +) and height from the axis of the centreline the "
             "sections were cut along" if centreline is not None else
             "chainage from the tunnel's first end along the principal axis of the kept points, "
             "across (left +) and height from the middle of its profile")
    chain = _chainage_figure(sec, prev, change, record)
    title = f"Inspection {record['tunnel']} / {record['epoch']}"
    if change is not None:
        change_html = _change_table(change, (record.get("params") or {}).get("alert_threshold"))
    else:
        change_html = ("<p class='note' id='no-change'>No earlier epoch of this tunnel to "
                       "compare with.</p>")
    qa = (record.get("qa") or {}).get("status")
    head = sections_headline(sec, primary_fit(record))
    if head["stations"] and not head["ok"]:
        # the guard judges the cleaning; it must not read as if the sections were usable
        badge = (f" <span class='status-suspect' id='sections-badge'>(guard {_e(qa or 'not run')}"
                 f"; no usable {_e(head['fit'])} fit of {head['stations']} sections)</span>")
    else:
        badge = f" <span class='status-{_e(qa)}'>({_e(qa)})</span>" if qa else ""
    generated = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{_e(title)}</title><style>{_CSS}</style>
<script>{plotly.offline.get_plotlyjs()}</script>
</head><body>
<header><h1>{_e(title)}{badge}</h1>
<nav><a href="../../{INDEX_NAME}">all epochs of {_e(record['tunnel'])}</a>
<a href="#cloud">3D view</a>
<a href="#chainage">along the chainage</a><a href="#change">change</a><a href="#plots">section
plots</a><a href="#files">outputs</a></nav></header>
<main>
<section id="run"><h2>Run</h2>{_facts(record, sec, run)}</section>
<section id="classes"><h2>Points per class</h2>{_class_table(record, class_names, keep)}</section>
<section id="cloud"><h2>The tunnel in 3D</h2>
<p class="note">What the run removed, in strong colours over the kept classes in pale tints,
beside the raw cloud: the same uniform sample of the labelled cloud in both views (at most
{max_points:,} points), in the tunnel's frame ({_e(frame)}; metres, the length drawn at most
{_MAX_LENGTH_RATIO:g} times the width). The camera starts before the first end looking along the
tunnel; the buttons turn it to the side or above. Drag to turn, scroll to zoom; the views follow
each other; click a class in the legend to hide it (the removed ones hidden: the cleaned
cloud).</p>
<div class="pair">
<figure class="plot">{_figure_html(class_fig, "fig-cloud-clean")}
<figcaption>classes: removed strong, kept pale</figcaption></figure>
<figure class="plot">{_figure_html(raw_fig, "fig-cloud-raw",
                                  [_RAW_POINTS.replace("{classes}", "fig-cloud-clean")])}
<figcaption>raw cloud as scanned</figcaption></figure>
</div></section>
<section id="chainage"><h2>Along the chainage</h2>
<figure class="plot">{_figure_html(chain, "fig-chainage")}<figcaption>1-sigma bars; good and
poor fits of the {_e(primary_fit(record))} fit, poor ones ringed in red; the raw fits can be
switched on from the legend.</figcaption></figure>
</section>
<section id="change"><h2>Change since the previous epoch</h2>{change_html}</section>
<section id="plots"><h2>Section plots</h2>{_png_figures(run)}</section>
<section id="files"><h2>Outputs</h2>{_outputs(run, record)}</section>
<p class="note">Written {generated} by tunnelclean {_e(record.get('code_version', ''))}.</p>
</main>
<script>{_SYNC_CAMERAS}</script>
</body></html>
"""


def write_report(run_dir: str | Path, record: dict, class_names: dict[int, str],
                 keep_codes: Iterable[int], max_points: int = DEFAULT_REPORT_POINTS,
                 seed: int = 0) -> Path:
    """Write ``report.html`` into the run folder (temporary name, then renamed)."""
    page = report_html(run_dir, record, class_names, keep_codes, max_points, seed)
    path = Path(run_dir) / REPORT_NAME
    with atomic_path(path) as tmp:
        tmp.write_text(page, encoding="utf-8")
    log.info("report %s (%.1f MB)", path, path.stat().st_size / 1e6)
    return path


# -- the tunnel's index ------------------------------------------------------------------------


def _mark_if_abandoned(rj: Path, rec: dict) -> dict:
    """A record still ``running`` whose process, on this machine, is gone (killed: SIGKILL, a
    power cut, a worker stopped) is rewritten as failed, "interrupted", so the index lists it
    and it does not look alive forever; a run on another host, or whose process lives, is left
    as it is."""
    import os
    import socket

    pid, host = rec.get("pid"), rec.get("host")
    if not isinstance(pid, int) or host != socket.gethostname():
        return rec
    try:
        os.kill(pid, 0)
        return rec                         # alive (or another user's process): still running
    except PermissionError:
        return rec
    except ProcessLookupError:
        pass
    rec = {**rec, "status": "failed", "error": f"interrupted: its process ({pid} on {host}) "
           "ended before the run finished; run it again (finished stages come from the cache)"}
    try:
        with atomic_path(rj) as tmp:
            tmp.write_text(strict_json(rec))
    except OSError as err:
        log.warning("%s: could not mark the interrupted run: %s", rj, err)
    return rec


def _runs_of(tunnel_dir: Path) -> tuple[list[tuple[Path, dict]], list[Path]]:
    """The complete and failed runs under ``runs/<tunnel>/`` (folder, record) and the unreadable
    records."""
    runs, bad = [], []
    for rj in sorted(tunnel_dir.glob("*/*/run.json")):
        try:
            rec = json.loads(rj.read_text())
        except (OSError, ValueError):
            log.warning("%s: unreadable run record, left out of the index", rj)
            bad.append(rj)
            continue
        if isinstance(rec, dict) and rec.get("status") == "running":
            rec = _mark_if_abandoned(rj, rec)
        if isinstance(rec, dict) and rec.get("status") in ("complete", "failed"):
            runs.append((rj.parent, rec))
    from tunnelclean_schemas.inspect import epoch_order

    runs.sort(key=lambda r: (epoch_order(r[1].get("epoch", "")), str(r[1].get("finished", ""))),
              reverse=True)
    return runs, bad


def tunnel_index_html(tunnel_dir: str | Path) -> str:
    """The index page of one tunnel: every complete run, newest epoch first, with its headline
    numbers (points, guard, sections, change since the previous epoch) and links to its report."""
    base = Path(tunnel_dir)
    runs, bad = _runs_of(base)
    rows = []
    for run, rec in runs:
        if rec.get("status") == "failed":
            finished = str(rec.get("finished", ""))[:19].replace("T", " ")
            rows.append(f"<tr class='failed' data-epoch='{_e(rec.get('epoch'))}'>"
                        f"<td class='nowrap'>{_e(rec.get('epoch'))}</td>"
                        f"<td class='nowrap'>{_e(rec.get('run_id'))}</td>"
                        f"<td class='nowrap'>{_e(finished)}</td><td></td>"
                        f"<td class='status-suspect'>failed</td>"
                        f"<td colspan='2'>{_e(rec.get('error', ''))}</td></tr>")
            continue
        report = run / REPORT_NAME if (run / REPORT_NAME).is_file() else run / "report.md"
        qa = (rec.get("qa") or {}).get("status", "")
        cmp = rec.get("comparison") or {}
        summ = rec.get("sections_summary") or {}
        alerts = int(cmp.get("alerts", 0)) if cmp else None
        change = "first epoch"
        if cmp:
            change = (f"vs {_e(cmp.get('previous_epoch'))}: <b>{alerts} alert(s)</b> over "
                      f"{cmp.get('stations')} stations, {max_dr_text(cmp)}")
            figures = change_figures(cmp)
            change += f"; {_e(figures)}" if figures else ""
        secs = ""
        if summ:
            secs = f"{summ.get('ok', '')} of {summ.get('stations', '')}"
            if summ.get("r_median_m") is not None:
                secs += f", r {summ['r_median_m']:.4f} m"
        finished = str(rec.get("finished", ""))[:19].replace("T", " ")
        cells = [f"<td class='nowrap'>{_e(rec.get('epoch'))}</td>",
                 f"<td class='nowrap'><a href='{_href(report, base)}'>"
                 f"{_e(rec.get('run_id'))}</a></td>",
                 f"<td class='nowrap'>{_e(finished)}</td>",
                 f"<td class='num'>{rec.get('points', 0):,}</td>",
                 f"<td class='status-{_e(qa)}'>{_e(qa)}</td>", f"<td>{secs}</td>",
                 f"<td>{change}</td>"]
        cls = " class='alert'" if alerts else ""
        rows.append(f"<tr{cls} data-epoch='{_e(rec.get('epoch'))}'>{''.join(cells)}</tr>")
    note = "".join(f"<li>left out: <code>{_e(p.relative_to(base))}</code> (unreadable)</li>"
                   for p in bad)
    name = base.name
    table = ("<table id='epochs'><tr><th>epoch</th><th>run (report)</th><th>finished (UTC)</th>"
             "<th>points</th><th>guard</th><th>good fits of stations, median radius</th>"
             "<th>headline change</th></tr>" + "".join(rows) + "</table>") if rows else \
        "<p class='note'>No inspection run yet.</p>"
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>Inspections of {_e(name)}</title>
<style>{_CSS}</style></head><body>
<header><h1>Inspections of {_e(name)}</h1></header>
<main><section><h2>Epochs, newest first</h2>{table}{f"<ul class='note'>{note}</ul>" if note else ""}
<p class="note">Rows with alerts are highlighted; failed runs say why. Written
{dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}.</p></section></main>
</body></html>
"""


def write_tunnel_index(tunnel_dir: str | Path) -> Path:
    """Write ``index.html`` into ``runs/<tunnel>/`` (temporary name, then renamed); rebuilt from
    the run records each time. Two runs finishing at once take turns (``.index.lock``, a
    blocking ``flock``): each lists the runs and writes the page while holding it, so the last
    writer's page lists every run complete by then, never an older listing written last."""
    import fcntl

    base = Path(tunnel_dir)
    path = base / INDEX_NAME
    with open(base / ".index.lock", "a") as lock:     # closing the file releases the lock
        fcntl.flock(lock, fcntl.LOCK_EX)
        page = tunnel_index_html(base)
        with atomic_path(path) as tmp:
            tmp.write_text(page, encoding="utf-8")
    return path
