"""Deformation between epochs at its true size: span and crown measured where they are, against
deformations no fitted model represents (an ellipse squeeze, a crown squeeze zero at the
springlines, a local wall bulge, a horseshoe's settlement and convergence); one reference frame
per tunnel (a settlement is not subtracted by each epoch's own axis; a tunnel that moves as a
whole shows the move); compare refuses two frames and takes the fit from the tables; the fit is
chosen from the section's shape; alignment files."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from tunnelclean.errors import InputFileError
from tunnelclean.geometry.extremes import measure_span_crown
from tunnelclean.geometry.frame import frame_id, load_alignment
from tunnelclean.io import PointCloud, write
from tunnelclean.section_tables import compare_epochs, run_sections
from tunnelclean.synth.deformed import deformed_profile, ring_points, tunnel_points
from tunnelclean_cli import app
from tunnelclean_schemas.sections import CompareParams, SectionsParams

CASES = [(kind, de, size) for kind in ("circle", "horseshoe", "multicentre", "box")
         for de, size in (("ellipse", 0.010), ("crown_squeeze", 0.010), ("wall_bulge", 0.005))]
CASES.append(("horseshoe", "settle_converge", 0.010))


def _section(profile, rng, rings=10):
    """One 10 cm slab at 1 cm ring spacing: 1 cm along the lining, 1 mm noise."""
    return np.concatenate([ring_points(profile, 0.01, 0.001, rng) for _ in range(rings)])


@pytest.mark.parametrize("kind,deformation,size", CASES)
def test_span_and_crown_changes_match_a_truth_no_model_represents(kind, deformation, size):
    rng = np.random.default_rng(abs(hash((kind, deformation))) % 2**32)
    before, after = deformed_profile(kind), deformed_profile(kind, deformation, size)
    a, b = (measure_span_crown(_section(p, rng)) for p in (before, after))
    assert b.crown - a.crown == pytest.approx(after.crown - before.crown, abs=0.0005)
    assert b.span - a.span == pytest.approx(after.span - before.span, abs=0.0005)
    # and each absolute value within a millimetre of the lining's own
    assert a.crown == pytest.approx(before.crown, abs=0.001)
    assert a.span == pytest.approx(before.span, abs=0.001)


@pytest.mark.parametrize("kind", ["circle", "horseshoe", "multicentre", "box"])
def test_span_and_crown_standard_errors_match_the_scatter_of_repeated_fits(kind):
    rng = np.random.default_rng(3)
    prof = deformed_profile(kind)
    fits = [measure_span_crown(_section(prof, rng, rings=4)) for _ in range(30)]
    for value, se in (("crown", "se_crown"), ("span", "se_span")):
        v = np.array([getattr(f, value) for f in fits])
        s = np.array([getattr(f, se) for f in fits])
        ratio = np.std(v, ddof=1) / np.sqrt(np.mean(s ** 2))
        assert 0.6 < ratio < 1.7, (value, ratio)


def test_an_open_crown_or_a_cut_wall_is_nan_not_an_extrapolation():
    rng = np.random.default_rng(4)
    prof = deformed_profile("circle")
    xy = _section(prof, rng)
    top = measure_span_crown(xy[xy[:, 1] < prof.crown - 0.5])      # the crown not scanned
    assert np.isnan(top.crown) and np.isfinite(top.span)
    side = measure_span_crown(xy[xy[:, 0] < 2.0])                  # one wall cut off
    assert np.isnan(side.span) and np.isfinite(side.crown)


def _leaning_box(lean, converge=0.0):
    """The box profile with both walls leaning out at the top by ``lean`` m per 2 m of height
    (about mid-height) and moved in by ``converge``: nearly straight walls, whose outermost level
    jumps from top to bottom when the lean reverses."""
    from tunnelclean.synth.deformed import DeformedProfile

    base = deformed_profile("box")
    xy = base.xy.copy()
    w = np.clip(np.abs(xy[:, 0]) - 3.0, 0.0, 1.0) ** 2         # the walls, not the roof
    xy[:, 0] += np.sign(xy[:, 0]) * w * (lean * (xy[:, 1] - 2.5) / 2.0 - converge)
    return DeformedProfile(xy, base.spring, base.crown, float(np.ptp(xy[:, 0])))


def _chord_change(before, after, y_left, y_right):
    """Truth: the change of the width between the walls at the given heights (the polylines)."""
    def x_at(prof, y, sign):
        wall = prof.xy[sign * prof.xy[:, 0] > 3.5]
        o = np.argsort(wall[:, 1])
        return float(np.interp(y, wall[o, 1], wall[o, 0]))
    return ((x_at(after, y_right, 1) - x_at(before, y_right, 1))
            - (x_at(after, y_left, -1) - x_at(before, y_left, -1)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_later_epoch_is_measured_where_the_reference_was(seed):
    """Walls that lean 2 mm the other way and converge 4 mm: each epoch's own outermost level
    lies metres from the other's (the widest chords are different chords); measured at the
    reference's wall heights, the change is the chord's, within 0.5 mm of the truth."""
    rng = np.random.default_rng(seed)
    before, after = _leaning_box(0.002), _leaning_box(-0.002, 0.004)
    a, xy_b = measure_span_crown(_section(before, rng)), _section(after, rng)
    own = measure_span_crown(xy_b)
    assert abs(own.span_y_right - a.span_y_right) > 1.0 and not own.at_reference
    b = measure_span_crown(xy_b, at=(a.crown_x, a.span_y_left, a.span_y_right))
    assert b.at_reference and (b.span_y_left, b.span_y_right) == (a.span_y_left, a.span_y_right)
    truth = _chord_change(before, after, a.span_y_left, a.span_y_right)
    assert truth < -0.009                       # the lean adds to the convergence up there
    assert b.span - a.span == pytest.approx(truth, abs=0.0005)
    assert b.crown - a.crown == pytest.approx(after.crown - before.crown, abs=0.0005)
    # a smooth wall's own extreme stays near the reference's: measured there, as without one
    s_before = measure_span_crown(_section(deformed_profile("horseshoe"), rng))
    xy_s = _section(deformed_profile("horseshoe", "settle_converge", 0.010), rng)
    kept = measure_span_crown(xy_s, at=(s_before.crown_x, s_before.span_y_left,
                                        s_before.span_y_right))
    assert not kept.at_reference and kept.span == measure_span_crown(xy_s).span


def _bumped_box(level, size=0.005):
    """The box profile with both walls out by ``size`` in a bump 0.6 m tall about ``level``:
    each wall is widest there."""
    from tunnelclean.synth.deformed import DeformedProfile

    base = deformed_profile("box")
    xy = base.xy.copy()
    w = np.clip(np.abs(xy[:, 0]) - 3.0, 0.0, 1.0) ** 2
    xy[:, 0] += np.sign(xy[:, 0]) * w * size * np.exp(-0.5 * ((xy[:, 1] - level) / 0.3) ** 2)
    return DeformedProfile(xy, base.spring, base.crown, float(np.ptp(xy[:, 0])))


def test_any_two_later_epochs_measured_against_one_reference_are_compared():
    """Epochs 2 and 3 compare with each other, not with the reference: their widest levels 0.42 m
    below and above the reference's (0.84 m apart) must not leave their span uncompared, so each
    measures at the reference's level once its own lies more than MEASURE_TOLERANCE away."""
    from tunnelclean.geometry.extremes import MEASURE_TOLERANCE, POSITION_TOLERANCE

    rng = np.random.default_rng(7)
    a = measure_span_crown(_section(_bumped_box(2.5), rng))
    assert abs(a.span_y_right - 2.5) < 0.1
    at = (a.crown_x, a.span_y_left, a.span_y_right)
    later = [measure_span_crown(_section(_bumped_box(2.5 + d), rng), at=at) for d in (-0.42, 0.42)]
    for m in later:
        assert m.at_reference and m.span_y_right == a.span_y_right
    assert abs(later[0].span_y_left - later[1].span_y_left) <= POSITION_TOLERANCE
    near = measure_span_crown(_section(_bumped_box(2.5 + 0.5 * MEASURE_TOLERANCE), rng), at=at)
    # within the tolerance: its own widest level (the flat roof's crown may take the reference's)
    assert near.span_y_right != a.span_y_right
    assert abs(near.span_y_right - (2.5 + 0.5 * MEASURE_TOLERANCE)) < 0.1


def test_a_reference_does_not_adopt_a_table_without_positions(tmp_path):
    import pyarrow as pa

    from tunnelclean.geometry.frame import LEVELS, REFERENCE_DIR, records_positions, \
        write_reference

    old = tmp_path / "old.parquet"
    pq.write_table(pa.table({"station": [1.0], "span": [8.0]}), old)
    assert not records_positions(old) and not records_positions(tmp_path / "missing.parquet")
    cl = load_alignment(_write_axis(tmp_path / "axis.csv"))
    (tmp_path / "t").mkdir()
    write_reference(tmp_path / "t", cl, {"made_from": "test"}, levels=old)
    assert (tmp_path / "t" / REFERENCE_DIR / "centreline.json").is_file()
    assert not (tmp_path / "t" / REFERENCE_DIR / LEVELS).exists()


def test_a_damaged_reference_table_is_refused_naming_it(tmp_path):
    """The reference's sections table is written only when whole and recording positions: one
    that no longer reads was damaged, and later epochs must not quietly measure elsewhere."""
    import pyarrow as pa

    from tunnelclean.geometry.extremes import POSITIONS
    from tunnelclean.geometry.frame import LEVELS, REFERENCE_DIR, read_reference, \
        write_reference

    good = tmp_path / "good.parquet"
    pq.write_table(pa.table({"station": [1.0], **{k: [0.5] for k in POSITIONS}}), good)
    cl = load_alignment(_write_axis(tmp_path / "axis.csv"))
    (tmp_path / "t").mkdir()
    ref = write_reference(tmp_path / "t", cl, {"made_from": "test"}, levels=good)
    assert ref["levels"] and Path(ref["levels"]).is_file()
    table = tmp_path / "t" / REFERENCE_DIR / LEVELS
    whole = table.read_bytes()
    table.write_bytes(whole[:40])                           # cut short
    with pytest.raises(InputFileError) as e:
        read_reference(tmp_path / "t")
    assert str(table) in str(e.value) and "remove" in str(e.value)
    # a readable table of an older version (no positions) is no reference table, not damage:
    # the next epoch gives the reference its positions
    from tunnelclean.geometry.frame import add_reference_levels

    pq.write_table(pa.table({"station": [1.0], "span": [8.0]}), table)
    assert read_reference(tmp_path / "t")["levels"] is None
    assert add_reference_levels(tmp_path / "t", good)
    assert read_reference(tmp_path / "t")["levels"] == str(table)


def _write_axis(path):
    path.write_text("0 0 0\n10 0 0\n")
    return path


def _box_epoch(path, profile, seed):
    rng = np.random.default_rng(seed)
    xyz, lining = tunnel_points(profile, 2.0, 0.01, 0.001, rng, floor=True)
    cls = np.where(lining, 64, 2).astype(np.uint8)
    return write(path, PointCloud(xyz=xyz + np.array([0.0, 0.0, 40.0]),
                                  attributes={"classification": cls}))


def test_sections_levels_from_measure_the_reference_chords_and_compare_skips_others(tmp_path):
    before, after = _leaning_box(0.002), _leaning_box(-0.002, 0.004)
    a, b = _box_epoch(tmp_path / "a.las", before, 1), _box_epoch(tmp_path / "b.las", after, 2)
    sa = run_sections(SectionsParams(input=a, out=tmp_path / "sa", lining_only=True,
                                     plots=False, fit="arcs"))
    ref_cl = tmp_path / "sa" / "centreline.json"
    own = run_sections(SectionsParams(input=b, out=tmp_path / "own", lining_only=True,
                                      plots=False, fit="arcs", centreline=ref_cl))
    res = compare_epochs(CompareParams(old=sa["sections"], new=own["sections"],
                                       out=tmp_path / "c-own"))
    ch = pq.read_table(res["table"]).to_pandas()
    # own extremes metres apart: no span change is made up, and no span alert fires
    apart = ch.span_crown_note.str.contains("span not compared", na=False)
    assert apart.sum() >= 1 and res["span_crown_not_compared"] == int(apart.sum())
    assert ch.d_span[apart].isna().all()
    assert not ch.reason[apart].str.contains("span").any()
    r = CliRunner().invoke(app, ["sections", str(b), "--out", str(tmp_path / "at"),
                                 "--lining-only", "--fit", "arcs", "--centreline", str(ref_cl),
                                 "--levels-from", sa["sections"]])
    assert r.exit_code == 0, r.output
    at = pq.read_table(tmp_path / "at" / "sections.parquet").to_pandas()
    ref = pq.read_table(sa["sections"]).to_pandas().set_index("station")
    measured = at[at.span.notna()]
    assert len(measured) >= 2 and measured.extremes_at_reference.all()
    res = compare_epochs(CompareParams(old=sa["sections"], new=tmp_path / "at" / "sections.parquet",
                                       out=tmp_path / "c-at"))
    ch = pq.read_table(res["table"]).to_pandas().dropna(subset=["d_span"])
    assert len(ch) >= 2 and res["span_crown_not_compared"] == 0
    for _, row in ch.iterrows():
        lv = ref.loc[row.station]
        # section heights from the frame's origin, the profile's from the floor (z = 40 m); the
        # section's +x wall is the world's +x wall where the frame's left points along +x
        h_left, h_right = lv.span_y_left + lv.frame_oz - 40.0, lv.span_y_right + lv.frame_oz - 40.0
        if lv.frame_lx < 0:
            h_left, h_right = h_right, h_left
        truth = _chord_change(before, after, h_left, h_right)
        assert row.d_span == pytest.approx(truth, abs=0.0005)
    # levels in another frame mean nothing there: refused, naming the file
    r = CliRunner().invoke(app, ["sections", str(b), "--out", str(tmp_path / "x"),
                                 "--lining-only", "--levels-from", sa["sections"]])
    assert r.exit_code == 2 and "sections.parquet" in r.output and "frame" in r.output


def _epoch(path, kind, deformation="none", size=0.0, seed=0, length=3.0, shift=(0, 0, 0)):
    """A georeferenced, yawed straight tunnel: lining (64) and floor (2), 1 cm, 1 mm noise."""
    rng = np.random.default_rng(seed)
    xyz, lining = tunnel_points(deformed_profile(kind, deformation, size), length, 0.01, 0.001,
                                rng, floor=True)
    yaw = np.radians(30.0)
    rot = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    xyz = xyz @ rot.T + np.array([512000.0, 5402000.0, 80.0]) + np.asarray(shift)
    cls = np.where(lining, 64, 2).astype(np.uint8)
    return write(path, PointCloud(xyz=xyz, attributes={"classification": cls}))


@pytest.fixture(scope="module")
def horseshoe(tmp_path_factory):
    """The issue's tunnel: epoch A, epoch B (crown settled 10 mm, walls 4 mm in), and A moved
    down 6 mm as a whole; A's sections in its own frame."""
    root = tmp_path_factory.mktemp("frame")
    a = _epoch(root / "a.las", "horseshoe", seed=1)
    b = _epoch(root / "b.las", "horseshoe", "settle_converge", 0.010, seed=2)
    moved = _epoch(root / "moved.las", "horseshoe", seed=3, shift=(0, 0, -0.006))
    sa = run_sections(SectionsParams(input=a, out=root / "sa", lining_only=True, plots=False))
    return root, a, b, moved, sa


def test_a_settlement_is_measured_whole_in_the_first_epochs_frame(horseshoe):
    root, _, b, _, sa = horseshoe
    assert sa["fit"] == "arcs" and sa["fit_reason"].endswith("; arcs")     # from the shape
    ref = root / "sa" / "centreline.json"
    sb = run_sections(SectionsParams(input=b, out=root / "sb", lining_only=True, plots=False,
                                     centreline=ref))
    assert sb["frame_id"] == sa["frame_id"] == frame_id(load_alignment(ref))
    res = compare_epochs(CompareParams(old=sa["sections"], new=sb["sections"], out=root / "c"))
    assert res["fit"] == "arcs" and res["frame_id"] == sa["frame_id"]  # fit from the tables
    ch = pq.read_table(res["table"]).to_pandas()
    assert len(ch) >= 2
    assert np.abs(ch.d_crown + 0.010).max() < 0.0005
    assert np.abs(ch.d_span + 0.008).max() < 0.0005
    assert res["median_d_crown_mm"] == pytest.approx(-10.0, abs=0.5)
    assert ch.alert.all() and set(ch.reason) == {"span and crown"}


def test_a_tunnel_that_moves_as_a_whole_shows_the_move(horseshoe):
    root, _, _, moved, sa = horseshoe
    sm = run_sections(SectionsParams(input=moved, out=root / "sm", lining_only=True, plots=False,
                                     centreline=root / "sa" / "centreline.json", fit="arcs"))
    ch = pq.read_table(compare_epochs(CompareParams(
        old=sa["sections"], new=sm["sections"], out=root / "cm", threshold=0.003))["table"]
    ).to_pandas()
    assert np.abs(ch.d_crown + 0.006).max() < 0.0005 and np.abs(ch.d_span).max() < 0.0005


def test_compare_refuses_tables_cut_in_different_frames(horseshoe):
    root, _, b, _, sa = horseshoe
    own = run_sections(SectionsParams(input=b, out=root / "own", lining_only=True, plots=False,
                                      chainages=[1.0, 2.0]))
    assert own["frame_id"] != sa["frame_id"]
    with pytest.raises(InputFileError) as e:
        compare_epochs(CompareParams(old=sa["sections"], new=own["sections"], out=root / "x"))
    msg = str(e.value)
    assert "frame" in msg and "--centreline" in msg and str(root / "sa" / "centreline.json") in msg
    assert not (root / "x").exists()                       # nothing written before the refusal
    r = CliRunner().invoke(app, ["compare", sa["sections"], own["sections"], "--out",
                                 str(root / "y")])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1


def test_the_fit_follows_the_shape(tmp_path):
    p = _epoch(tmp_path / "ring.las", "circle", length=3.0)
    res = run_sections(SectionsParams(input=p, out=tmp_path / "s", lining_only=True, plots=False))
    assert res["fit"] == "circle"
    sec = pq.read_table(res["sections"]).to_pandas()
    assert set(sec.fit) == {"circle"} and sec.crown.notna().all() and sec.span.notna().all()


def test_alignment_files_give_the_frame_and_bad_ones_one_line(tmp_path):
    p = _epoch(tmp_path / "t.las", "circle", length=2.0)
    yaw = np.radians(30.0)
    d = np.array([-np.sin(yaw), np.cos(yaw), 0.0])          # the tunnel runs along rotated +y
    o = np.array([512000.0, 5402000.0, 80.0 + 1.9])          # the ring's centre line
    pts = [o + t * d for t in (-1.0, 3.0)]
    text = "# chainage x y z\n" + "\n".join(f"{1250 + t:.3f}, {q[0]:.4f}, {q[1]:.4f}, {q[2]:.4f}"
                                            for t, q in zip((-1.0, 3.0), pts))
    (tmp_path / "axis.csv").write_text(text)
    cl = load_alignment(tmp_path / "axis.csv")
    assert cl.s[0] == pytest.approx(1249.0) and not cl.curved
    res = run_sections(SectionsParams(input=p, out=tmp_path / "s", lining_only=True, plots=False,
                                      centreline=tmp_path / "axis.csv", spacing=0.5))
    sec = pq.read_table(res["sections"]).to_pandas()
    assert sec.station.min() >= 1250.0 - 1e-6 and sec.station.max() <= 1252.0 + 1e-6
    ok = sec[sec.status == "ok"]
    # the alignment runs through the ring's centre: centre (0, 0) and the crown 2.75 m above
    assert np.abs(ok.x_c).max() < 0.002 and np.abs(ok.crown - 2.75).max() < 0.002
    (tmp_path / "bad.json").write_text("{not json")
    (tmp_path / "bin.dat").write_bytes(b"\x00\xff" * 100)
    for bad in ("bad.json", "bin.dat"):
        r = CliRunner().invoke(app, ["sections", str(p), "--out", str(tmp_path / bad[:3]),
                                     "--centreline", str(tmp_path / bad)])
        assert r.exit_code == 2 and bad in r.output, r.output
        assert len(r.output.strip().splitlines()) == 1


def test_angle_windows_wrap_round_and_nonsense_is_refused(tmp_path):
    from tunnelclean.geometry.sections import angle_mask

    ang = np.radians(np.array([-170.0, -90.0, 0.0, 90.0, 170.0]))
    xy = np.stack([np.cos(ang), np.sin(ang)], 1)
    assert angle_mask(xy, [(100.0, -100.0)]).tolist() == [False, True, True, True, False]
    p = _epoch(tmp_path / "t.las", "circle", length=0.5)
    for bad in (["--exclude-angles", "nan:10"], ["--exclude-angles", "10:10"],
                ["--exclude-angles", "-200:10"], ["--chainages", "nan"],
                ["--thickness", "1e6"]):
        r = CliRunner().invoke(app, ["sections", str(p), "--out", str(tmp_path / "o"), *bad])
        assert r.exit_code == 2, (bad, r.output)


def _inspections(small_tunnel, tiny_model, runs):
    from tunnelclean_flows.inspection import run_inspect
    from tunnelclean_schemas.inspect import InspectParams

    def inspect(scan, epoch):
        return run_inspect(InspectParams(input=scan, tunnel="t1", epoch=epoch, runs=runs,
                                         model=str(tiny_model), tile_length=8.0, workers=1,
                                         section_spacing=2.0))

    return inspect


@pytest.mark.server
def test_inspections_of_one_tunnel_share_its_first_epochs_frame(small_tunnel, tiny_model,
                                                                tmp_path, prefect_server):
    """Two inspections of one tunnel: the scan, then the same bytes under another name (every
    stage from the cache). The first makes the tunnel's reference; the second is cut in it, and
    its outputs carry its own name and are its own files."""
    import json
    import os
    import shutil
    from pathlib import Path

    renamed = shutil.copy(small_tunnel, tmp_path / "renamed.laz")
    runs = tmp_path / "runs"
    inspect = _inspections(small_tunnel, tiny_model, runs)
    a = inspect(small_tunnel, "2026-01")
    ref = json.loads((runs / "t1" / "reference" / "reference.json").read_text())
    assert ref["fit"] == "circle" and "2026-01" in ref["made_from"]
    b = inspect(renamed, "2026-02")
    rec_b = json.loads((Path(b["run_dir"]) / "run.json").read_text())
    assert all(name.startswith("renamed.") for name in rec_b["outputs"].values())
    for name in rec_b["outputs"].values():
        placed = Path(b["run_dir"]) / name
        assert not os.path.samefile(placed, next(Path(a["run_dir"]).glob(f"*{name[7:]}")))
    assert rec_b["frame"]["frame_id"] == ref["frame_id"] and "reference" in rec_b["frame"]["source"]
    # the fit was "auto": the second epoch takes the first's and says why, not "as asked"
    assert rec_b["sections_fit"] == "circle"
    assert "since epoch 2026-01" in rec_b["sections_fit_reason"]
    assert "as asked" not in rec_b["sections_fit_reason"]
    assert b["comparison"]["alerts"] == 0 and b["comparison"]["fit"] == "circle"
    # the first epoch's sections are the reference's span and crown positions (the same bytes:
    # the second epoch's own extremes are the same, so it measured at them)
    sec_ref = pq.read_table(runs / "t1" / "reference" / "sections.parquet").to_pandas()
    sec_b = pq.read_table(Path(b["run_dir"]) / "sections.parquet").to_pandas()
    cols = ["crown_x", "span_y_left", "span_y_right"]
    assert np.allclose(sec_b[cols], sec_ref[cols], equal_nan=True)
    assert not sec_b.extremes_at_reference.any()
    assert b["comparison"]["span_crown_not_compared"] == 0
    md = (Path(b["run_dir"]) / "report.md").read_text()
    assert "reference frame" in md and ref["frame_id"] in md


@pytest.mark.slow       # about 60 s: a third denoise of the tunnel; in make test-all
@pytest.mark.server
def test_an_inspection_of_the_tunnel_moved_down_shows_the_move(small_tunnel, tiny_model,
                                                               tmp_path, prefect_server):
    """The scan moved down 5 mm as a whole: the inspect flow shows the 5 mm as a crown and
    centre change, which each epoch's own axis (moving with the tunnel) would hide."""
    import laspy

    las = laspy.read(small_tunnel)
    las.z = las.z - 0.005
    las.write(tmp_path / "moved.laz")
    inspect = _inspections(small_tunnel, tiny_model, tmp_path / "runs")
    inspect(small_tunnel, "2026-01")
    cmp = inspect(tmp_path / "moved.laz", "2026-03")["comparison"]
    assert cmp["previous_epoch"] == "2026-01" and cmp["fit"] == "circle"
    assert cmp["median_d_crown_mm"] == pytest.approx(-5.0, abs=1.0)
    ch = pq.read_table(cmp["table"]).to_pandas()
    assert np.abs(ch.d_crown + 0.005).max() < 0.0005          # every station, absolute
    assert np.median(ch.dy_c) == pytest.approx(-0.005, abs=0.001)
    assert np.abs(np.median(ch.dr)) < 0.001


def _sections_table(path, stations, status, r, x_c, fit="circle"):
    import pandas as pd

    from tunnelclean.io.tables import write_table
    from tunnelclean_schemas.tables import SECTIONS, conform

    n = len(stations)
    df = pd.DataFrame({"station": stations, "fit": fit, "source": "clean", "status": status,
                       "r": r, "se_r": 1e-4, "x_c": x_c, "y_c": 0.0, "se_x_c": 1e-4,
                       "se_y_c": 1e-4, "span": 5.5, "se_span": 1e-4, "crown": 2.75,
                       "se_crown": 1e-4, "frame_id": "f" * 16, "n_points": 500})
    df = df.assign(ring=pd.array([pd.NA] * n, dtype="Int32"))
    write_table(conform(df, SECTIONS), path)
    return path


@pytest.mark.parametrize("fit", ["arcs", "circle"])
def test_radius_and_centre_of_a_poor_fit_are_blank_not_metres(tmp_path, fit):
    """A chain of arcs that is not ok in either epoch (a rough lining) has a radius and centre
    that mean nothing: the change table leaves them blank and says why, while span and crown
    (local fits) stand. A poor circle keeps its robust centre's change (a whole-tunnel move
    shows) without a radius or centre alert; a good fit's radius change is kept and alerts."""
    from tunnelclean.section_tables import NO_FIT_NOTE

    old = _sections_table(tmp_path / "a.parquet", [1.0, 2.0], ["poor_fit", "ok"], [3.0, 2.75],
                          [0.0, 0.0], fit)
    new = _sections_table(tmp_path / "b.parquet", [1.0, 2.0], ["poor_fit", "ok"], [55.0, 2.76],
                          [-30.0, 0.0], fit)
    res = compare_epochs(CompareParams(old=old, new=new, out=tmp_path / "c"))
    ch = pq.read_table(res["table"]).to_pandas().set_index("station")
    import json       # the folder records which table was the earlier (swapped: every sign flips)

    rec = json.loads((tmp_path / "c" / "compare.json").read_text())
    assert rec["old"] == str(old.absolute()) and rec["new"] == str(new.absolute())
    assert rec["summary"]["alerts"] == res["alerts"]
    blank = np.isnan(ch.loc[1.0, ["dr", "centre_shift", "dx_c", "se_dr"]].astype(float))
    assert blank.all() if fit == "arcs" else not blank.any()
    assert ch.loc[1.0, "reason"] == NO_FIT_NOTE and not ch.loc[1.0, "alert"]
    if fit == "circle":          # arcs are judged by span and crown alone
        assert ch.loc[2.0, "dr"] == pytest.approx(0.01) and ch.loc[2.0, "alert"]
    assert ch.d_span.to_numpy() == pytest.approx([0.0, 0.0])


def test_compare_with_no_common_station_and_sections_of_another_tunnel_are_refused(tmp_path):
    """A sections table of another tunnel's stations gives no change at all: refused, naming
    both; and a scan cut on a centreline it does not lie on (another tunnel, other coordinates)
    is refused before any fit, as inspect refuses it."""
    old = _sections_table(tmp_path / "a.parquet", [1.0, 2.0], ["ok", "ok"], [2.75, 2.75],
                          [0.0, 0.0])
    new = _sections_table(tmp_path / "b.parquet", [40.0, 41.0], ["ok", "ok"], [2.75, 2.75],
                          [0.0, 0.0])
    with pytest.raises(InputFileError) as e:
        compare_epochs(CompareParams(old=old, new=new, out=tmp_path / "c"))
    assert "b.parquet" in str(e.value) and "a.parquet" in str(e.value) and "station" in str(e.value)
    scan = _box_epoch(tmp_path / "box.laz", deformed_profile("box"), seed=1)   # along y, z 40
    r = CliRunner().invoke(app, ["sections", str(scan), "--out", str(tmp_path / "s"),
                                 "--centreline", str(_write_axis(tmp_path / "axis.csv"))])
    assert r.exit_code == 2, r.output
    assert "off the tunnel's reference centreline" in r.output and "--centreline" in r.output
    assert not (tmp_path / "s").exists()


def _rough(profile, amplitude, correlation, rng):
    """The profile's polyline made rough: a smooth random field along its arc length
    (``amplitude`` m rms, bumps ``correlation`` m wide) moved along the normals."""
    from tunnelclean.synth.deformed import DeformedProfile

    xy = profile.xy
    u = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
    centres = np.arange(0.0, u[-1], correlation / 2)
    f = (rng.normal(0, 1, len(centres))[None, :]
         * np.exp(-0.5 * ((u[:, None] - centres[None, :]) / correlation) ** 2)).sum(1)
    t = np.gradient(xy, axis=0)
    t /= np.linalg.norm(t, axis=1)[:, None]
    return DeformedProfile(xy + (amplitude * f / f.std())[:, None] * np.c_[t[:, 1], -t[:, 0]],
                           profile.spring, profile.crown, profile.span)


def _scan(profile, n, noise, rng):
    """``n`` points at random places along the profile (another scan of the same surface)."""
    xy = profile.xy
    u = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
    t = rng.uniform(0, u[-1], n)
    p = np.stack([np.interp(t, u, xy[:, 0]), np.interp(t, u, xy[:, 1])], 1)
    return p + rng.normal(0, noise, p.shape)


@pytest.mark.parametrize("kind", ["box", "horseshoe"])
def test_span_and_crown_errors_hold_on_a_rough_lining(kind):
    """Linings rough by 2 cm (bumps 5 cm wide), each scanned 12 times at other places: the
    scatter of span and crown over the scans is what their SEs must say (pooled over 4
    linings: one lining's ratio varies by about 40 %). A local fit's own SE assumes independent
    residuals and falls short (which bump is the extreme changes with the scan); with the
    resampled spread it matches."""
    var, ms = {}, {}
    for seed in range(11, 15):
        rng = np.random.default_rng(seed)
        surface = _rough(deformed_profile(kind), 0.02, 0.05, rng)
        scans = [_scan(surface, 1500, 0.002, rng) for _ in range(12)]
        for k in (0, None):          # the fits' SEs alone, and the product's
            fits = [measure_span_crown(xy, bootstrap=k) for xy in scans]
            for value in ("crown", "span"):
                v = np.array([getattr(f, value) for f in fits])
                s = np.array([getattr(f, f"se_{value}") for f in fits])
                if np.isfinite(v).sum() >= 6:
                    var.setdefault((k, value), []).append(np.nanvar(v, ddof=1))
                    ms.setdefault((k, value), []).append(np.nanmean(s ** 2))
    ratio = {key: float(np.sqrt(np.mean(var[key]) / np.mean(ms[key]))) for key in var}
    for value in ("crown", "span"):
        assert 0.6 < ratio[None, value] < 1.5, (value, ratio)
    assert max(ratio[0, "crown"], ratio[0, "span"]) > 1.7, ratio     # the fits' SEs alone
