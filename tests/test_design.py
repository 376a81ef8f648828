"""Design profiles: the YAML schema and its errors, radial deviation from a design or from the
run's median section, the clearance envelope, aligning a design to a fitted centreline, and the
sections / compare command line end to end on two synthetic epochs."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from tunnelclean_schemas.design import DesignProfile, load_design
from tunnelclean_schemas.sections import SectionsParams
from tunnelclean_schemas.tables import ANGLE_CHANGE, DEVIATION
from test_arcs import CONVERGE, HORSESHOE, SETTLE, _sections, _tunnel
from tunnelclean.errors import ConfigError, MissingFileError
from tunnelclean.geometry.design import align_design, clearance, design_curve, deviations
from tunnelclean_cli import app

# the true horseshoe 8.5 m wide (horseshoe_arcs): crown arc about the centre, walls of radius
# 8.5 m down to the pavement 2.15 m below the centre
WALL = float(np.degrees(np.arcsin(2.15 / 8.5)))
DESIGN = f"""name: horseshoe 8.5 x 6.4
profile:
  - arc: {{cx: -4.25, cy: 0.0, radius: 8.5, start_deg: {-WALL:.6f}, end_deg: 0.0}}
  - arc: {{cx: 0.0, cy: 0.0, radius: 4.25, start_deg: 0.0, end_deg: 180.0}}
  - arc: {{cx: 4.25, cy: 0.0, radius: 8.5, start_deg: 180.0, end_deg: {180 + WALL:.6f}}}
"""


@pytest.fixture(scope="module")
def epochs():
    """Sections of a horseshoe before and after a 10 mm crown settlement and 4 mm of wall
    convergence (independent noise), on the true centreline."""
    a = _tunnel(HORSESHOE, seed=1, length=2.0)
    b = _tunnel(HORSESHOE, seed=2, length=2.0,
                deformation={"crown_settlement": SETTLE, "wall_convergence": CONVERGE})
    return _sections(a, [0.6, 1.4]), _sections(b, [0.6, 1.4])


@pytest.fixture
def design_file(tmp_path):
    p = tmp_path / "design.yaml"
    p.write_text(DESIGN)
    return p


def test_design_yaml_is_checked(tmp_path, design_file):
    d = load_design(design_file)
    assert d.name == "horseshoe 8.5 x 6.4" and len(d.profile) == 3 and d.centre == (0.0, 0.0)
    assert DesignProfile(circle=2.75).circle == 2.75
    bad = tmp_path / "bad.yaml"
    bad.write_text(DESIGN.replace("radius: 4.25", "raduis: 4.25"))
    with pytest.raises(ConfigError, match="bad.yaml.*raduis"):
        load_design(bad)
    bad.write_text("circle: 2.75\n" + DESIGN)
    with pytest.raises(ConfigError, match="either 'circle'"):
        load_design(bad)
    with pytest.raises(MissingFileError, match="no such design"):
        load_design(tmp_path / "nope.yaml")
    gap = DESIGN.replace("cx: 4.25, cy: 0.0", "cx: 4.30, cy: 0.0")
    with pytest.raises(ConfigError, match="element 3 starts 50.0 mm from where element 2 ends"):
        design_curve(DesignProfile.model_validate(__import__("yaml").safe_load(gap)))


def test_deviation_from_the_design_measures_the_deformation(epochs, design_file):
    design = design_curve(load_design(design_file))
    assert design.span == pytest.approx(8.5, abs=1e-6) and design.crown == pytest.approx(4.25)
    before, _ = deviations(epochs[0], design, "clean")
    after, name = deviations(epochs[1], design, "clean")
    assert name == "horseshoe 8.5 x 6.4" and set(before.reference_name) == {name}
    assert set(DEVIATION.names) - {"run_id"} <= set(before.columns)
    # undeformed: on the design within the noise, each degree backed by its points
    assert np.abs(before.deviation).median() < 0.0003 and before.n_points.min() >= 3
    assert before.se_deviation.median() == pytest.approx(0.0011 / np.sqrt(before.n_points.median()),
                                                         rel=0.5)
    assert {-180.0, -20.0, 0.0, 90.0, 179.0} <= set(before.angle_deg)
    for st in (0.6, 1.4):
        at = after[after.station == st].set_index("angle_deg").deviation
        assert at.loc[90.0] == pytest.approx(-SETTLE, abs=0.0005)          # crown settled
        assert at.loc[0.0] == pytest.approx(-CONVERGE, abs=0.0005)          # walls moved in
        assert at.loc[-180.0] == pytest.approx(-CONVERGE, abs=0.0005)
        # on the crown arc the similarity moves the lining by -c + (c - s) sin(angle)
        assert at.loc[45.0] == pytest.approx(-CONVERGE + (CONVERGE - SETTLE) * np.sin(np.pi / 4),
                                             abs=0.0005)


def test_median_section_is_the_reference_without_a_design(epochs):
    dev, name = deviations(epochs[0], None, "raw")
    assert name == "median section"
    assert np.abs(dev.deviation).median() < 0.0005
    # radius is about the section origin: the crown arc's 4.25 m above it
    assert dev[dev.angle_deg == 90.0].radius.to_numpy() == pytest.approx(4.25, abs=0.001)


def test_clearance_envelope(epochs, tmp_path):
    box = """name: gauge
circle: 4.25
envelope:
  - line: {x0: 2.0, y0: -2.0, x1: 2.0, y1: 3.0}
  - line: {x0: 2.0, y0: 3.0, x1: -2.0, y1: 3.0}
  - line: {x0: -2.0, y0: 3.0, x1: -2.0, y1: -2.0}
"""
    (tmp_path / "g.yaml").write_text(box)
    design = design_curve(load_design(tmp_path / "g.yaml"))
    clr = clearance(epochs[0], design, "clean")
    assert (clr.n_inside == 0).all()
    # the crown arc's nearest approach to the gauge's top corners (2, 3)
    assert clr.min_clearance.to_numpy() == pytest.approx(4.25 - np.hypot(2.0, 3.0), abs=0.005)
    (tmp_path / "g.yaml").write_text(box.replace("1: 3.0", "1: 4.5").replace("0: 3.0", "0: 4.5"))
    clr = clearance(epochs[0], design_curve(load_design(tmp_path / "g.yaml")), "clean")
    assert (clr.n_inside > 100).all() and (clr.min_clearance < -0.2).all()


def test_design_aligned_onto_the_points(epochs, tmp_path):
    (tmp_path / "d.yaml").write_text(DESIGN.replace("cy: 0.0", "cy: 0.3") +
                                     "centre: [0.0, 0.3]\nalign: true\n")
    design = design_curve(load_design(tmp_path / "d.yaml"))
    moved = align_design(design, epochs[0])
    assert moved.shift == pytest.approx((0.0, -0.3), abs=0.001)
    assert moved.pole == pytest.approx([0.0, 0.0], abs=0.001)
    dev, _ = deviations(epochs[0], moved, "clean")
    assert np.abs(dev.deviation).median() < 0.0005


@pytest.mark.slow
def test_sections_and_compare_command_line_end_to_end(tmp_path, design_file):
    """Two epochs written as LAZ, their sections by the command line on the first epoch's axis,
    and the change between them: span, crown and per degree."""
    from tunnelclean.io import PointCloud, write

    runner = CliRunner()
    secs = []
    centreline = None
    for k, de in enumerate((None, {"crown_settlement": SETTLE, "wall_convergence": CONVERGE})):
        t = _tunnel(HORSESHOE, seed=1 + k, length=3.0, deformation=de)
        laz = write(tmp_path / f"e{k}.laz", PointCloud(xyz=t.xyz, attributes={
            "classification": t.classification}))
        if centreline is None:       # the axis of the scan, reused by the later epoch
            centreline = tmp_path / "centreline.json"
            centreline.write_text(json.dumps({"s": t.truth["centreline"]["chainage"],
                                              "centre": t.truth["centreline"]["centre"],
                                              "curved": False}))
        out = tmp_path / f"s{k}"
        r = runner.invoke(app, ["sections", str(laz), "--out", str(out), "--fit", "arcs",
                                "--arcs", "3", "--lining-only", "--design", str(design_file),
                                "--centreline", str(centreline), "--spacing", "1"])
        assert r.exit_code == 0, r.output
        secs.append(out / "sections.parquet")
        for name in ("deviation.parquet", "deviation_map.png", "span_crown.png", "section_fit.png"):
            assert (out / name).stat().st_size > 1000, name
    r = runner.invoke(app, ["compare", str(secs[0]), str(secs[1]), "--out", str(tmp_path / "c"),
                            "--fit", "arcs"])
    assert r.exit_code == 0, r.output
    res = json.loads(r.output)
    ch = pq.read_table(res["table"]).to_pandas()
    assert len(ch) >= 2 and np.abs(ch.d_crown + SETTLE).max() <= 0.0015
    assert np.abs(ch.d_span + 2 * CONVERGE).max() <= 0.0015
    ang = pq.read_table(res["angle_change"])
    assert ang.schema.equals(ANGLE_CHANGE, check_metadata=False)
    a = ang.to_pandas().groupby("angle_deg").change.median()
    assert a.loc[90.0] == pytest.approx(-SETTLE, abs=0.0005)
    assert a.loc[0.0] == pytest.approx(-CONVERGE, abs=0.0005)
    assert (tmp_path / "c" / "angle_change.png").exists()


def test_command_line_refuses_bad_arc_options(tmp_path, design_file):
    p = tmp_path / "x.xyz"
    th = np.linspace(0, 2 * np.pi, 5000)
    np.savetxt(p, np.c_[np.linspace(0, 5, 5000), 2.75 * np.cos(th), 2.75 * np.sin(th)])
    r = CliRunner().invoke(app, ["sections", str(p), "--out", str(tmp_path / "o"), "--fit",
                                 "arcs", "--arcs", "4"])
    assert r.exit_code == 2 and "n_arcs" in r.output
    (tmp_path / "bad.yaml").write_text("circle: -1\n")
    r = CliRunner().invoke(app, ["sections", str(p), "--out", str(tmp_path / "o"), "--design",
                                 str(tmp_path / "bad.yaml")])
    assert r.exit_code == 2 and "bad.yaml" in r.output
    assert SectionsParams(input=p, out=tmp_path / "o", fit="arcs", n_arcs=5, invert=True,
                          design=design_file).n_arcs == 5


@pytest.mark.slow
@pytest.mark.server
def test_inspect_flow_fits_arcs_and_compares_epochs(small_tunnel, tiny_model, tmp_path,
                                                    prefect_server):
    """`fit: arcs` in the inspect flow's parameters: its sections stage fits chains of arcs,
    measures from the design, and the second epoch's comparison holds span, crown and the
    per-degree change (same scan twice: no change, no alert)."""
    from tunnelclean_flows.inspection import run_inspect
    from tunnelclean_schemas.inspect import InspectParams

    (tmp_path / "d.yaml").write_text("name: metro\ncircle: 2.75\nalign: true\n")
    base = dict(input=small_tunnel, tunnel="t1", runs=tmp_path / "runs", model=str(tiny_model),
                tile_length=8.0, section_spacing=2.0, workers=1, fit="arcs", n_arcs=3,
                design=tmp_path / "d.yaml")
    run_inspect(InspectParams(epoch="2026-01", **base))
    b = run_inspect(InspectParams(epoch="2026-02", **base))
    run = json.loads((Path(b["run_dir"]) / "run.json").read_text())
    sec = pq.read_table(Path(b["run_dir"]) / "sections.parquet").to_pandas()
    arcs = sec[sec.fit == "arcs"]
    assert len(arcs) >= 10 and (arcs.n_arcs[arcs.status != "failed"] == 3).all()
    dev = pq.read_table(Path(b["run_dir"]) / "deviation.parquet").to_pandas()
    assert set(dev.reference_name) == {"metro"} and len(dev) > 1000
    cmp = b["comparison"]
    assert cmp["alerts"] == 0 and cmp["max_abs_d_crown_mm"] < 1.0
    assert Path(cmp["angle_change"]).exists() and run["params"]["fit"] == "arcs"


@pytest.mark.parametrize("reverse,sparser", [(False, False), (True, False), (False, True)])
def test_angle_change_alerts_only_where_both_epochs_see_the_degree_alike(tmp_path, reverse,
                                                                         sparser):
    """A degree whose points halve between epochs (a fixture kept in one, removed in the other)
    compares different parts of the surface: its decimetre "change" is no alert. The same
    change over two neighbouring degrees that both epochs hold alike is; one degree alone is
    not (a rough lining's median passes by chance). An epoch scanned sparser throughout keeps
    its alerts."""
    import pandas as pd

    from tunnelclean.section_tables import ANGLE_SUPPORT_RATIO, compare_angles
    from tunnelclean_schemas.sections import CompareParams

    angles = [9.0, 10.0, 11.0, 12.0, 30.0]
    def table(radius, counts):
        return pd.DataFrame({
            "station": 10.0, "ring": pd.array([pd.NA] * len(angles), dtype="Int32"),
            "source": "clean", "angle_deg": angles, "radius": radius, "reference": 3.0,
            "deviation": 0.0, "se_deviation": 0.001, "n_points": counts,
            "pole_x": 0.0, "pole_y": 0.0, "reference_name": "median section"})

    paths = []
    for k, (radius, counts) in enumerate((([3.0] * 5, [12] * 5),
                                          ([3.1, 3.1, 3.1, 3.0, 3.1], [12, 12, 5, 12, 12]))):
        if reverse:        # the degree gained points instead
            counts = [12] * 5 if k == 1 else [12, 12, 5, 12, 12]
        if sparser and k == 1:      # an epoch scanned sparser throughout keeps its alerts
            counts = [c // 3 for c in counts]
        d = tmp_path / f"e{k}"
        d.mkdir()
        table(radius, counts).to_parquet(d / "deviation.parquet")
        paths.append(d / "sections.parquet")
        paths[-1].write_bytes(b"")
    secs = pd.DataFrame({"source": ["clean"]})
    p = CompareParams.model_construct(old=paths[0], new=paths[1], out=tmp_path, threshold=0.005,
                                      sigma_factor=3.0, station_tolerance=0.25)
    res = compare_angles(p, secs, secs, tmp_path)
    ang = pq.read_table(res["angle_change"]).to_pandas().set_index("angle_deg")
    assert ang.change.loc[[9.0, 10.0, 11.0, 30.0]].to_numpy() == pytest.approx([0.1] * 4)
    assert 5 / 12 < ANGLE_SUPPORT_RATIO
    assert list(ang.compared) == [True, True, False, True, True]
    assert list(ang.alert) == [True, True, False, False, False]
    assert res["angle_alerts"] == 2 and res["angle_support_changed"] == 1


def test_a_degree_on_two_surfaces_gets_the_order_statistics_se():
    """Five points of a degree, 2 on one surface and 3 on another 8 cm out: the median sits on
    the outer one and the MAD is a few millimetres, but one point more or less moves the median
    8 cm. The SE is the median's order-statistic interval (here the whole range / 3.92), not the
    MAD's; on one surface with 1 mm noise both agree."""
    from tunnelclean.geometry.design import _bin_medians

    v = np.array([3.214, 3.221, 3.296, 3.297, 3.299])
    med, cnt, se = _bin_medians(np.zeros(5, int), v)
    assert med[0] == pytest.approx(3.296) and cnt[0] == 5
    assert se[0] == pytest.approx((3.299 - 3.214) / 3.92, rel=1e-6)
    rng = np.random.default_rng(3)
    b = np.repeat(np.arange(360), 40)
    _, _, se1 = _bin_medians(b, rng.normal(3.0, 0.001, len(b)))
    assert np.median(se1) == pytest.approx(1.2533 * 0.001 / np.sqrt(40), rel=0.2)
