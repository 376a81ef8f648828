"""The HTML inspection report and the tunnel's index, opened from disk in a real browser
(Debian's chromium driven by Playwright, WebGL by SwiftShader): two epochs of a synthetic tunnel,
the second with a local 12 mm convergence, so some stations alert and the others do not. Also
the cloud sample of the 3D views and the report's errors on bad inputs, without a browser."""
from __future__ import annotations

import io
import json
import os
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


def _rgb(colour: str) -> tuple[int, int, int]:
    return tuple(int(colour[i:i + 2], 16) for i in (1, 3, 5))


def _save_png(png: bytes, path: Path, limit: int = 300_000) -> None:
    """A screenshot saved for the docs, in a 256-colour palette where it would pass ``limit``
    bytes."""
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    img.save(path, optimize=True)
    if path.stat().st_size > limit:
        img.quantize(256, method=Image.Quantize.MAXCOVERAGE).save(path, optimize=True)


@pytest.mark.slow       # two inspect epochs (about 60 s) and a browser: in make test-all and CI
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
    from tunnelclean.report.plots import CLASS_COLOURS

    pngs = [name for name, _ in PNG_FIGURES if (run / name).is_file()]
    # plotly.js, the PNG figures in base64, at most 20 bytes a sampled point (its coordinates
    # once, in the class view, about 17 bytes; its grey level in the raw view), text
    bound = len(plotly.offline.get_plotlyjs()) + sum(4 / 3 * (run / p).stat().st_size
                                                     for p in pngs) + 20 * CAP + 150_000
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

    # the clouds: the cap holds; the class view holds every sampled point, one trace per class,
    # the removed class ('other': the wuxi scheme keeps the lining only) drawn, visible and
    # strong, the kept lining pale
    n_raw = page.evaluate(f"{_LENGTH}(document.getElementById('fig-cloud-raw').data[0].x)")
    classes = page.evaluate(
        f"document.getElementById('fig-cloud-clean').data.map(t => ({{name: t.name, "
        f"n: {_LENGTH}(t.x), kept: t.meta.kept, visible: t.visible, colour: t.marker.color, "
        f"size: t.marker.size}}))")
    assert n_raw == min(CAP, record["points"])
    counts = record["counts_by_class"]
    total = sum(counts.values())
    assert {c["name"].split(" ")[0]: c["kept"] for c in classes} == {"lining": True,
                                                                     "other": False}
    assert sum(c["n"] for c in classes) == n_raw
    for c in classes:
        name = c["name"].split(" ")[0]
        assert c["n"] == pytest.approx(counts[name] / total * n_raw, rel=0.05), c
        assert c["visible"] in (None, True), c                 # drawn from the start
        assert c["name"].endswith("kept" if c["kept"] else "removed"), c
        assert (c["colour"] == CLASS_COLOURS[name]) != c["kept"], c
    removed, kept = [next(c for c in classes if c["kept"] is k) for k in (False, True)]
    assert removed["n"] > 1000 and removed["size"] > kept["size"]

    # the frame is the tunnel's: chainage along the 20 m tunnel, across its 5.5 m, titles
    # without world offsets; the camera starts before the first end looking along the tunnel
    scene = page.evaluate("JSON.stringify(document.getElementById('fig-cloud-clean')"
                          ".layout.scene)")
    scene = json.loads(scene)
    titles = [scene[f"{a}axis"]["title"]["text"] for a in "xyz"]
    assert titles == ["chainage (m)", "across (m)", "height (m)"]
    assert not any("- -" in t for t in titles)
    spans = [np.ptp(scene[f"{a}axis"]["range"]) for a in "xyz"]
    assert spans[0] == pytest.approx(TUNNEL["length"], abs=1.5), spans
    assert spans[1] == pytest.approx(2 * TUNNEL["profile"]["radius"], abs=0.8), spans
    assert scene["aspectratio"]["x"] <= 3.0 + 1e-9
    eye, centre = (np.array([scene["camera"][k][a] for a in "xyz"]) for k in ("eye", "center"))
    look = centre - eye
    assert look[0] > 0 and abs(look[0]) > 3 * np.hypot(look[1], look[2]), look

    # the 3D canvases draw: many non-white pixels; the removed class's red in the class view
    # only, the pale lining around it
    shots = {}
    for fig in ("fig-cloud-raw", "fig-cloud-clean"):
        canvas = page.locator(f"#{fig} canvas").first
        box = canvas.bounding_box()
        assert box["width"] > 300 and box["height"] > 300
        shots[fig] = _pixels(canvas.screenshot())
    for fig, px in shots.items():
        drawn = (np.abs(px - 255).sum(axis=2) > 30).mean()
        assert drawn > 0.02, f"{fig}: only {100 * drawn:.2f} % of the canvas drawn"
    share = {fig: {c: (np.abs(px - _rgb(colour)).sum(axis=2) < 40).mean()
                   for c, colour in (("removed", removed["colour"]), ("kept", kept["colour"]))}
             for fig, px in shots.items()}
    assert share["fig-cloud-clean"]["removed"] > 0.01, share
    assert share["fig-cloud-clean"]["kept"] > 0.01, share
    assert share["fig-cloud-raw"]["removed"] < 0.001, share
    if os.environ.get("REPORT_3D_PNG"):            # the picture of docs/the-inspection-report.md
        _save_png(page.locator("#fig-cloud-clean").screenshot(), Path(os.environ["REPORT_3D_PNG"]))

    # the legend switches one class off and on; the other stays drawn
    item = page.locator("#fig-cloud-clean .legend .traces", has_text=removed["name"])
    hidden = ("document.getElementById('fig-cloud-clean').data.every(t => "
              "(t.visible === 'legendonly') === {})")
    item.click()
    page.wait_for_function(hidden.format("!t.meta.kept"), timeout=10_000)
    item.click()
    page.wait_for_function(hidden.format("false"), timeout=10_000)

    # a camera button turns the class view to the side, and the raw view follows it
    page.locator("#fig-cloud-clean .updatemenu-button", has_text="from the side").click()
    eye = "id => JSON.stringify((document.getElementById(id).layout.scene.camera || {}).eye)"
    page.wait_for_function(f"({eye})('fig-cloud-raw') === ({eye})('fig-cloud-clean') && "
                           f"JSON.parse(({eye})('fig-cloud-raw')).x === 0", polling=200,
                           timeout=20_000)
    side = page.evaluate(f"({eye})('fig-cloud-raw')")

    # a drag turns the raw view, and the class view follows its camera
    box = page.locator("#fig-cloud-raw canvas").first.bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 120, y + 30, steps=2)
    page.mouse.up()
    page.wait_for_function(f"({eye})('fig-cloud-clean') === ({eye})('fig-cloud-raw') && "
                           f"({eye})('fig-cloud-raw') !== {json.dumps(side)}", polling=200,
                           timeout=20_000)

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


@pytest.mark.slow       # two inspect epochs (about 60 s) and a browser: in make test-all and CI
def test_tunnel_index_lists_the_epochs_newest_first(epochs, browser):
    from tunnelclean_cli.console import inspect_summary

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


@pytest.mark.slow       # the two inspect epochs of the browser tests (about 60 s): in make test-all and CI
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


def _yawed_tube(n: int = 8_000, length: float = 40.0, r: float = 2.75, yaw_deg: float = 27.0,
                grade: float = 0.02):
    """A CloudSample of a tube along ``yaw_deg`` (from x, towards y) rising ``grade``: lining
    (64) and pavement (2) kept, noise (7) and ancillary (65) inside the lining removed; and the
    points' true chainage, across (left +) and height from the axis, the axis and its start."""
    from tunnelclean.report.html import CloudSample

    rng = np.random.default_rng(4)
    yaw = np.radians(yaw_deg)
    t = np.array([np.cos(yaw), np.sin(yaw), grade])
    t /= np.linalg.norm(t)
    left = np.cross([0.0, 0.0, 1.0], t)
    left /= np.linalg.norm(left)
    up = np.cross(t, left)
    codes = rng.choice(np.array([64, 2, 7, 65], dtype=np.uint8), n, p=[0.7, 0.15, 0.1, 0.05])
    a = rng.uniform(0, 2 * np.pi, n)
    rad = np.select([codes == 64, codes == 7, codes == 65], [r, rng.uniform(0.5, 2.5, n), r - 0.2])
    local = np.stack([rng.uniform(0, length, n), rad * np.cos(a), rad * np.sin(a)], axis=1)
    floor = codes == 2
    local[floor, 1:] = np.stack([rng.uniform(-2, 2, floor.sum()), np.full(floor.sum(), -2.0)], 1)
    start = np.array([512000.0, 5402000.0, 200.0])
    world = start + local @ np.stack([t, left, up])
    origin = np.floor(world.min(axis=0))
    sample = CloudSample(xyz=(world - origin).astype(np.float32), codes=codes,
                         shade=rng.integers(0, 256, n).astype(np.uint8), shade_of="intensity",
                         origin=origin, total=n)
    return sample, local, t, start


def test_class_view_shows_the_removed_classes_along_the_tunnel():
    """The 3D views of a tube yawed 27 degrees off the x axis: in the tunnel's frame (its
    principal axis, or a given centreline), the camera looking along it, the removed classes
    one strong trace each over the pale kept ones, titles without world offsets."""
    from tunnelclean.geometry.axis import Centreline
    from tunnelclean.report.html import _cloud_figures, tunnel_frame
    from tunnelclean.report.plots import CLASS_COLOURS

    sample, truth, axis, start = _yawed_tube()
    keep = {64, 2}
    names = {64: "lining", 2: "pavement", 7: "noise", 65: "ancillary"}
    local, how = tunnel_frame(sample, keep)
    assert "principal axis" in how and local.dtype == np.float32
    # the principal axis is the tube's: chainage from its first end, across and height to a
    # few centimetres (the profile's middle: the lining's, with the pavement inside it)
    assert np.abs(local[:, 0] - (truth[:, 0] - truth[sample.codes == 64, 0].min())).max() < 0.05
    assert np.abs(local[:, 1] - truth[:, 1]).max() < 0.1
    assert np.abs(local[:, 2] - truth[:, 2]).max() < 0.1
    # a centreline gives the sections' chainage and offsets exactly
    cl = Centreline.straight(start - 5 * axis, axis, 50.0)
    exact, how = tunnel_frame(sample, keep, cl)
    assert "centreline" in how
    assert np.abs(exact - (truth + [5.0, 0, 0])).max() < 2e-3

    classes, raw = _cloud_figures(sample, names, keep)
    traces = {t.meta["code"]: t for t in classes.data}
    assert set(traces) == {64, 2, 7, 65} and [t.name for t in raw.data] == ["raw"]
    assert sum(len(t.x) for t in classes.data) == len(sample.xyz)
    # the raw view carries grey levels only, in the class traces' order: the page gives it
    # their coordinates
    assert len(raw.data[0].x) == 0 and raw.data[0].meta["points_of"] == "classes"
    order = np.concatenate([np.flatnonzero(sample.codes == t.meta["code"]) for t in classes.data])
    assert np.array_equal(raw.data[0].marker.color, sample.shade[order])
    for code, t in traces.items():
        n = int((sample.codes == code).sum())
        kept = code in keep
        assert len(t.x) == n > 0 and t.meta["kept"] is kept and t.visible in (None, True)
        assert t.name == f"{names[code]} ({code}): {n:,} {'kept' if kept else 'removed'}"
        assert t.legendgroup == ("kept" if kept else "removed")
        assert (t.marker.color == CLASS_COLOURS[names[code]]) is not kept
    assert min(traces[c].marker.size for c in (7, 65)) > max(traces[c].marker.size for c in keep)
    assert classes.layout.legend.groupclick == "toggleitem"      # a click hides one class
    for fig in (classes, raw):
        scene = fig.layout.scene
        titles = [scene[f"{a}axis"].title.text for a in "xyz"]
        assert titles == ["chainage (m)", "across (m)", "height (m)"]
        assert not any("- -" in t for t in titles)
        # the 40 m tube drawn 3 widths long, not 7; its whole length inside the box
        assert scene.aspectratio.x == pytest.approx(3.0) and scene.aspectratio.y == 1.0
        lo, hi = scene.xaxis.range
        assert lo < 0.0 and 40.0 < hi < 42.0
        eye, centre = (np.array([getattr(scene.camera, k)[a] for a in "xyz"])
                       for k in ("eye", "center"))
        look = centre - eye
        assert look[0] > 3 * np.hypot(look[1], look[2])           # along the chainage
        assert eye[0] < -scene.aspectratio.x / 2                   # from before the first end
    labels = [b.label for b in classes.layout.updatemenus[0].buttons]
    assert labels == ["along the tunnel", "from the side", "from above"]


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

    from tunnelclean.io.tables import write_table
    from tunnelclean_schemas.tables import SECTIONS, conform

    write_table(conform(pd.DataFrame({"station": [0.0], "fit": ["circle"], "source": ["clean"],
                                      "status": ["ok"], "r": [2.75]}), SECTIONS),
                tmp_path / "sections.parquet")
    with pytest.raises(MissingFileError, match="x.labelled.laz: no such cloud"):
        write_report(tmp_path, record, {64: "lining"}, [64])
    with pytest.raises(InputFileError, match="run.json: lists no labelled output"):
        write_report(tmp_path, {**record, "outputs": {"clean": "x.clean.laz"}}, {64: "lining"},
                     [64])
    assert not (tmp_path / "report.html").exists()


def test_a_run_whose_fits_are_all_poor_says_no_fit_is_usable(tmp_path, tube_cloud):
    """ringo with circles: every station a poor fit. The report's header is not a green "ok"
    (the guard judges the cleaning, not the sections), the sections row, report.md and the
    console all say that no fit is usable."""
    import re

    import numpy as np
    import pandas as pd

    from tunnelclean.io import write
    from tunnelclean.io.tables import write_table
    from tunnelclean.report.html import report_html, sections_headline
    from tunnelclean.report.markdown import inspection_markdown
    from tunnelclean_cli.console import inspect_summary
    from tunnelclean_schemas.tables import SECTIONS, conform

    tube_cloud.attributes["classification"] = np.full(len(tube_cloud.xyz), 64, np.uint8)
    write(tmp_path / "x.labelled.laz", tube_cloud)
    sec = conform(pd.DataFrame({"station": [0.0, 2.0, 4.0], "fit": ["circle"] * 3,
                                "source": ["clean"] * 3, "status": ["poor_fit"] * 3,
                                "r": [2.7, 2.9, 2.6]}), SECTIONS)
    write_table(sec, tmp_path / "sections.parquet")
    record = {"tunnel": "t", "epoch": "e", "run_id": "r", "input": "x.laz", "points": 24_000,
              "input_sha256": "sha256:" + "0" * 64, "method": {"method": "randla"},
              "counts_by_class": {"lining": 24_000}, "timings_s": {"denoise": 1.0},
              "outputs": {"labelled": "x.labelled.laz"}, "sections": "sections.parquet",
              "sections_fit": "circle", "qa": {"status": "ok", "reasons": [], "surface_removed": 0.01,
                                                            "stations_flagged": 0, "stations_judged": 2}}
    page = report_html(tmp_path, record, {64: "lining"}, [64], max_points=2_000)
    assert "no fit is usable" in page
    badge = re.search(r"id='sections-badge'>([^<]*)<", page)
    assert badge and "no usable circle fit of 3 sections" in badge.group(1)
    assert "<span class='status-ok'>(ok)</span>" not in page
    head = sections_headline(sec.to_pandas(), "circle")
    assert (head["stations"], head["ok"], head["poor"]) == (3, 0, 3)
    md = inspection_markdown(record, sec.to_pandas())
    assert "0 good and 3 poor circle fits: no fit is usable" in md
    import json

    (tmp_path / "run.json").write_text(json.dumps(record | {"sections_summary": head}))
    console = "\n".join(inspect_summary({"run_dir": str(tmp_path), "qa": record["qa"]}))
    assert "sections:  3 stations of the clean cloud, 0 good and 3 poor circle fits: " \
           "no fit is usable" in console
    # compared with an epoch that had no good fit either: no "nan mm" anywhere, and run.json is
    # JSON that any reader parses (no NaN token)
    from tunnelclean.io.common import strict_json
    from tunnelclean.report.html import tunnel_index_html

    cmp = {"previous_epoch": "e0", "alerts": 0, "stations": 3, "stations_fit_ok": 0,
           "max_abs_dr_mm": float("nan"), "median_d_crown_mm": float("nan"),
           "median_d_span_mm": float("nan"), "max_abs_d_span_mm": float("nan"),
           "max_abs_d_crown_mm": float("nan")}
    rec2 = record | {"comparison": cmp, "status": "complete", "sections_summary": head}
    md = inspection_markdown(rec2, sec.to_pandas())
    run = tmp_path / "t" / "e" / "r"
    run.mkdir(parents=True)
    text = strict_json(rec2)
    (run / "run.json").write_text(text)
    json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in run.json"))
    index = tunnel_index_html(tmp_path / "t")
    for out in (md, index):
        assert "nan mm" not in out.lower() and "max |dr|: none" in out
