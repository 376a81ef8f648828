"""The HTML inspection report and the tunnel's index, opened from disk in a real browser
(Debian's chromium driven by Playwright, WebGL by SwiftShader): two epochs of a synthetic tunnel,
the second with a local 12 mm convergence, so some stations alert and the others do not. Also
the cloud sample of the 3D views and the report's errors on bad inputs, without a browser."""
from __future__ import annotations

import io
import json
import time
from pathlib import Path
from urllib.parse import unquote

import numpy as np
import pyarrow.parquet as pq
import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
CAP = 30_000                      # report_points of the test runs: a quick page to draw
SHRINK = 0.012                    # m: the second epoch's convergence between WINDOW's chainages
WINDOW = (11.5, 18.5)
LINING_BLUE = (0x4C, 0x72, 0xB0)  # CLASS_COLOURS["lining"]


#: A 20 m circular tunnel (r 2.75 m) with noise clusters and stray points but no components,
#: so the cleaned lining's circle fits are good and a change of the lining is measured.
TUNNEL = {"name": "report", "scheme": "wuxi", "length": 20.0, "resolution": 0.035,
          "profile": {"kind": "circle", "radius": 2.75, "pavement_z": -2.0},
          "cavities": {"ratio_lining": 0.1, "ratio_pavement": 0.05, "max_radius": 0.5},
          "noise": {"stray_ratio": 0.001},
          "pose": {"yaw_deg": 27.0, "offset": [512000.0, 5402000.0, 200.0]}}


def _scan(path: Path, converge: bool) -> Path:
    """The synthetic scan as LAZ; with ``converge`` every point between the WINDOW chainages is
    scaled towards the true axis so the lining's radius there is SHRINK smaller."""
    from tunnelclean.geometry.axis import Centreline
    from tunnelclean.io import PointCloud, write
    from tunnelclean.synth import generate
    from tunnelclean_schemas.synth import SynthParams

    t = generate(SynthParams.model_validate(TUNNEL), 5)
    xyz = t.xyz.copy()
    if converge:
        cl = Centreline.from_points(np.asarray(t.truth["centreline"]["centre"]), False)
        loc = cl.to_local(xyz)
        m = (loc[:, 0] > WINDOW[0]) & (loc[:, 0] < WINDOW[1])
        loc[m, 1:] *= 1 - SHRINK / TUNNEL["profile"]["radius"]
        xyz[m] = cl.to_world(loc[m])
    return write(path, PointCloud(xyz=xyz, attributes={}), classification=t.classification)


@pytest.fixture(scope="module")
def epochs(tmp_path_factory, prefect_server):
    """Two inspections of tunnel 't' (the geometric method: no model to train) in one runs
    folder: 2026-01 the synthetic scan, 2026-02 the same scan converged 12 mm over 7 m."""
    from tunnelclean_flows.inspection import run_inspect
    from tunnelclean_schemas.inspect import InspectParams

    root = tmp_path_factory.mktemp("report")
    base = dict(tunnel="t", runs=root / "runs", method="geometric", tile_length=10.0,
                section_spacing=1.0, workers=1, report_points=CAP)
    t0 = time.perf_counter()
    a = run_inspect(InspectParams(input=_scan(root / "scan-1.laz", False), epoch="2026-01", **base))
    b = run_inspect(InspectParams(input=_scan(root / "scan-2.laz", True), epoch="2026-02", **base))
    print(f"\ntwo inspections: {time.perf_counter() - t0:.1f} s")
    return a, b


@pytest.fixture(scope="module")
def browser():
    """Chromium from the system packages; skipped only where it is absent or cannot start."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail("the playwright package is missing: run `make setup` (the [dev] extra)")
    if not CHROMIUM.is_file():
        pytest.skip(f"{CHROMIUM} is not installed (`make system-deps` installs Debian's "
                    "chromium; it could not here)")
    pw = sync_playwright().start()
    try:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
    except Exception as exc:
        pw.stop()
        pytest.skip(f"{CHROMIUM} cannot be launched: {exc}")
    yield b
    b.close()
    pw.stop()


def _open(browser, path: Path):
    """A page at ``file://path`` and the problems it reported: console errors, page errors and
    any request that is not to a file or a data URI (the page must need no network)."""
    page = browser.new_page(viewport={"width": 1500, "height": 1000})
    problems = []
    page.on("console", lambda m: problems.append(f"console {m.type}: {m.text}")
            if m.type == "error" else None)
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on("request", lambda r: problems.append(f"request: {r.url}")
            if not r.url.startswith(("file:", "data:")) else None)
    page.goto(path.resolve().as_uri())
    return page, problems


#: the length of a figure's data array, plain or a plotly typed array ({dtype, bdata})
_LENGTH = ("(a => (Array.isArray(a) || ArrayBuffer.isView(a)) ? a.length : "
           "atob(a.bdata).length / {f4: 4, f8: 8, u1: 1, i4: 4}[a.dtype])")


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def test_report_opens_in_a_browser_and_shows_the_run(epochs, browser):
    a, b = epochs
    run = Path(b["run_dir"])
    record = json.loads((run / "run.json").read_text())
    html_path = run / "report.html"
    assert b["report"] == str(html_path) and html_path.is_file()
    text = html_path.read_text()
    assert text.count("plotly.js v") == 1                   # plotly.js embedded once
    import plotly.offline

    from tunnelclean.report.html import PNG_FIGURES, _png_id

    pngs = [name for name, _ in PNG_FIGURES if (run / name).is_file()]
    # plotly.js, the PNG figures in base64, at most 34 bytes a sampled point (both views), text
    bound = len(plotly.offline.get_plotlyjs()) + sum(4 / 3 * (run / p).stat().st_size
                                                     for p in pngs) + 34 * CAP + 100_000
    size_mb = html_path.stat().st_size / 1e6
    assert html_path.stat().st_size < bound, (size_mb, bound / 1e6)
    t0 = time.perf_counter()
    page, problems = _open(browser, html_path)
    figs = ["fig-cloud-raw", "fig-cloud-clean", "fig-chainage"]
    page.wait_for_function("ids => ids.every(i => document.getElementById(i) && "
                           "document.getElementById(i).dataset.ready === '1')", arg=figs,
                           timeout=60_000)
    page.wait_for_timeout(500)                               # a frame for the WebGL scenes

    # every figure and table is there
    for t in ("facts", "class-counts", "epoch-change", "outputs"):
        assert page.locator(f"#{t}").count() == 1, t
    assert {"section_fit.png", "along_chainage.png", "comparison/epoch_change.png"} <= set(pngs)
    for name in pngs:
        img = page.locator(f"#{_png_id(name)} img")
        assert img.evaluate("i => i.complete && i.naturalWidth") > 100, name
    # the chainage figure: this epoch (clean, raw) and the previous one, and the change
    names = page.evaluate("document.getElementById('fig-chainage').data.map(t => t.name)")
    assert {"2026-02 clean", "2026-02 raw", "2026-01 clean", "radius change"} <= set(names)

    # the clouds: the cap holds, the cleaned view is the sample's kept points, by class
    n_raw = page.evaluate(f"{_LENGTH}(document.getElementById('fig-cloud-raw').data[0].x)")
    clean = page.evaluate(f"document.getElementById('fig-cloud-clean').data"
                          f".map(t => [t.name, {_LENGTH}(t.x)])")
    assert n_raw == min(CAP, record["points"])
    counts = record["counts_by_class"]
    share = counts["lining"] / sum(counts.values())
    assert [n.split(" ")[0] for n, _ in clean] == ["lining"]   # the wuxi scheme keeps lining
    assert clean[0][1] == pytest.approx(share * n_raw, rel=0.05)

    # the 3D canvases draw: many non-white pixels; lining blue in the cleaned view only
    shots = {}
    for fig in ("fig-cloud-raw", "fig-cloud-clean"):
        canvas = page.locator(f"#{fig} canvas").first
        box = canvas.bounding_box()
        assert box["width"] > 300 and box["height"] > 300
        shots[fig] = _pixels(canvas.screenshot())
    for fig, px in shots.items():
        drawn = (np.abs(px - 255).sum(axis=2) > 30).mean()
        assert drawn > 0.02, f"{fig}: only {100 * drawn:.2f} % of the canvas drawn"
    blue = {fig: (np.abs(px - LINING_BLUE).sum(axis=2) < 40).mean() for fig, px in shots.items()}
    assert blue["fig-cloud-clean"] > 0.01 and blue["fig-cloud-raw"] < 0.001, blue

    # a drag turns the raw view, and the cleaned view follows its camera
    box = page.locator("#fig-cloud-raw canvas").first.bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 120, y + 30, steps=2)
    page.mouse.up()
    eye = "id => JSON.stringify((document.getElementById(id).layout.scene.camera || {}).eye)"
    page.wait_for_function(f"({eye})('fig-cloud-clean') === ({eye})('fig-cloud-raw') && "
                           f"({eye})('fig-cloud-raw') !== undefined", polling=200, timeout=20_000)

    # the run's facts, with a link to the previous epoch's report
    facts = page.locator("#facts").inner_text()
    assert record["input_sha256"] in facts and record["input"] in facts
    prev = page.locator("#facts a").get_attribute("href")
    assert (run / unquote(prev)).resolve() == (Path(a["run_dir"]) / "report.html").resolve()
    assert page.locator("#qa-status").inner_text() == record["qa"]["status"]
    suspect = page.locator("#suspect-stations").inner_text()
    assert suspect == "none" if not record["qa"]["suspect_stations"] else "m" in suspect
    rows = page.locator("#class-counts tr[data-class]")
    assert rows.count() == len(counts)
    for k in range(rows.count()):
        cells = rows.nth(k).locator("td").all_inner_texts()
        assert int(cells[2].replace(",", "")) == counts[cells[0].strip()]

    # alert rows are marked: exactly the stations the comparison table flags
    change = pq.read_table(run / "comparison" / "epoch_change.parquet").to_pandas()
    flagged = {f"{s:.3f}" for s in change.station[change.alert]}
    assert flagged and len(flagged) < len(change)
    marked = set(page.locator("#epoch-change tr.alert").evaluate_all(
        "rs => rs.map(r => r.dataset.station)"))
    assert marked == flagged
    assert page.locator("#epoch-change tr[data-station]").count() == len(change)
    inside = change.station[change.alert].between(*WINDOW).mean()
    assert inside == 1.0 and b["comparison"]["alerts"] == len(flagged)
    colours = page.evaluate("""() => {
        const bg = s => getComputedStyle(document.querySelector(s + ' td')).backgroundColor;
        return [bg('#epoch-change tr.alert'), bg('#epoch-change tr[data-station]:not(.alert)')];
    }""")
    assert colours[0] != colours[1]

    # outputs: relative links to files of the run folder, the LAZ and Parquet among them
    hrefs = page.locator("#outputs a").evaluate_all("as => as.map(a => a.getAttribute('href'))")
    assert all(not h.startswith(("/", "file:")) and (run / unquote(h)).is_file() for h in hrefs)
    assert {record["outputs"]["labelled"], record["outputs"]["clean"], "sections.parquet",
            "comparison/epoch_change.parquet"} <= {unquote(h) for h in hrefs}
    assert problems == [], problems
    print(f"\nreport {size_mb:.2f} MB, opened and checked in {time.perf_counter() - t0:.1f} s")
    page.close()


def test_tunnel_index_lists_the_epochs_newest_first(epochs, browser):
    from tunnelclean.console import inspect_summary

    a, b = epochs
    index = Path(b["index"])
    assert index == Path(b["run_dir"]).parent.parent / "index.html"
    summary = "\n".join(inspect_summary(b))       # the console's summary names both pages
    first = Path(a["report"]).read_text()           # the first epoch has nothing to compare
    assert "id='no-change'" in first and "id='epoch-change'" not in first
    assert f"report     {b['report']}" in summary and f"index      {index}" in summary
    page, problems = _open(browser, index)
    rows = page.locator("#epochs tr[data-epoch]")
    assert rows.evaluate_all("rs => rs.map(r => r.dataset.epoch)") == ["2026-02", "2026-01"]
    assert rows.nth(0).get_attribute("class") == "alert"
    assert not rows.nth(1).get_attribute("class")
    newest = rows.nth(0).inner_text()
    summ = json.loads((Path(b["run_dir"]) / "run.json").read_text())["sections_summary"]
    assert summ["stations"] >= 19 and summ["ok"] >= 18 and summ["source"] == "clean"
    assert f"{b['comparison']['alerts']} alert(s)" in newest
    assert f"{summ['ok']} of {summ['stations']}, r {summ['r_median_m']:.4f} m" in newest
    link = rows.nth(0).locator("a")
    assert unquote(link.get_attribute("href")) == \
        str(Path(b["run_dir"]).relative_to(index.parent) / "report.html")
    target = (Path(b["run_dir"]) / "report.html").resolve().as_uri()
    link.click(no_wait_after=True)                 # the browser resolves it to the report
    page.wait_for_url(target, wait_until="commit")
    assert problems == [], problems
    page.close()


def test_report_link_artifact(epochs, prefect_server):
    """The inspect flow publishes a link to report.html as a Prefect artifact."""
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import ArtifactFilter, ArtifactFilterKey

    with get_client(sync_client=True) as c:      # Playwright's loop holds this thread's asyncio
        arts = c.read_artifacts(artifact_filter=ArtifactFilter(
            key=ArtifactFilterKey(any_=["report-t-2026-02"])))
    assert arts and arts[0].type == "markdown"    # Prefect stores a link as Markdown
    assert (Path(epochs[1]["run_dir"]) / "report.html").resolve().as_uri() in arts[0].data


# -- without a browser -------------------------------------------------------------------------


def test_cloud_sample_is_uniform_capped_and_independent_of_chunks(tmp_path):
    from tunnelclean.io import PointCloud, write
    from tunnelclean.report.html import sample_cloud

    rng = np.random.default_rng(0)
    n = 50_000
    xyz = rng.uniform(0, 10, (n, 3)) + [512000.0, 5402000.0, 200.0]
    codes = np.where(np.arange(n) < n // 4, 7, 64).astype(np.uint8)
    path = write(tmp_path / "c.laz", PointCloud(xyz=xyz, attributes={
        "intensity": rng.integers(0, 4000, n).astype(np.uint16)}), classification=codes)
    s = sample_cloud(path, 5_000, seed=3, chunk_size=7_000)
    t = sample_cloud(path, 5_000, seed=3, chunk_size=50_000)
    assert s.total == n and len(s.xyz) == 5_000 and s.xyz.dtype == np.float32
    assert np.array_equal(s.xyz, t.xyz) and np.array_equal(s.codes, t.codes)
    assert s.shade_of == "intensity" and s.shade.dtype == np.uint8
    world = s.xyz.astype(np.float64) + s.origin
    assert np.abs(world - np.round(world, 3)).max() < 2e-3      # the file's mm, not float32 m
    assert (s.codes == 7).mean() == pytest.approx(0.25, abs=0.03)
    assert len(sample_cloud(path, 10 ** 6).xyz) == n             # a cap above the cloud: all


def test_report_names_the_bad_file(tmp_path):
    from tunnelclean.errors import InputFileError, MissingFileError
    from tunnelclean.report.html import sample_cloud, write_report

    record = {"tunnel": "t", "epoch": "e", "run_id": "r", "input": "x.laz",
              "outputs": {"labelled": "x.labelled.laz"}, "sections": "sections.parquet"}
    with pytest.raises(MissingFileError, match="sections.parquet: no such table"):
        write_report(tmp_path, record, {64: "lining"}, [64])
    (tmp_path / "sections.parquet").write_bytes(b"not parquet")
    with pytest.raises(InputFileError, match="sections.parquet: cannot be read as Parquet"):
        write_report(tmp_path, record, {64: "lining"}, [64])
    with pytest.raises(MissingFileError, match="x.labelled.laz: no such cloud"):
        sample_cloud(tmp_path / "x.labelled.laz")
    import pandas as pd

    from tunnelclean.section_tables import write_table
    from tunnelclean_schemas.tables import SECTIONS

    write_table(pd.DataFrame({"station": [0.0], "fit": ["circle"], "source": ["clean"],
                              "status": ["ok"], "r": [2.75]}), SECTIONS,
                tmp_path / "sections.parquet")
    with pytest.raises(MissingFileError, match="x.labelled.laz: no such cloud"):
        write_report(tmp_path, record, {64: "lining"}, [64])
    with pytest.raises(InputFileError, match="run.json: lists no labelled output"):
        write_report(tmp_path, {**record, "outputs": {"clean": "x.clean.laz"}}, {64: "lining"},
                     [64])
    assert not (tmp_path / "report.html").exists()
