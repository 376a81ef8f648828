"""Make docs/img/report.png, the README's picture of an inspection report (report.html), of a
SYNTHETIC tunnel only: 20 m of the `demo` preset (curved, graded metro tunnel, georeferenced),
inspected twice with the default model by the command line, the second epoch generated with the
same seed and a 10 mm crown settlement with 4 mm of wall convergence (the generator's deformation
options), so the report compares two epochs. Chromium (Debian's, `make system-deps`) driven by
Playwright (the [dev] extra) opens the report from disk and photographs its top: the run's facts,
the points per class and the two 3D views.

    .venv/bin/python docs/make_report_screenshot.py [--out out/report-shot] [--report R.html]
"""
from __future__ import annotations

import argparse
import io
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
CHROMIUM_ARGS = ["--no-sandbox", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
EPOCHS = {"2026-01": {}, "2026-02": {"deformation.crown_settlement": 0.010,
                                     "deformation.wall_convergence": 0.004}}


def scans(out: Path) -> dict[str, Path]:
    from tunnelclean.synth.batch import synthesize_local
    from tunnelclean_schemas.synth import SynthesizeParams

    paths = {}
    for epoch, deform in EPOCHS.items():
        m = synthesize_local(SynthesizeParams(preset="demo", n=1, out=out / epoch, seed=7,
                                              workers=1, overwrite=True,
                                              overrides={"length": 20.0, **deform}))
        paths[epoch] = out / epoch / m["samples"][0]["laz"]
    return paths


def inspect(scan: Path, epoch: str, runs: Path) -> None:
    cmd = [sys.executable, "-m", "tunnelclean_cli", "inspect", str(scan), "--tunnel",
           "demo-line", "--epoch", epoch, "--runs", str(runs), "--workers", "1"]
    print(" ".join(cmd[2:]), flush=True)
    subprocess.run(cmd, check=True)


def screenshot(report: Path, png: Path, width: int = 1400) -> None:
    from PIL import Image
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=CHROMIUM_ARGS)
        page = browser.new_page(viewport={"width": width, "height": 1000})
        # a report is megabytes of plotly and points, drawn by software WebGL: give it time
        page.goto(report.resolve().as_uri(), timeout=180_000)
        page.wait_for_function("['fig-cloud-raw', 'fig-cloud-clean'].every(i => "
                               "document.getElementById(i).dataset.ready === '1')",
                               timeout=180_000)
        page.wait_for_timeout(1000)
        box = page.locator("#cloud").bounding_box()
        shot = page.screenshot(full_page=True, clip={"x": 0, "y": 0, "width": width,
                                                     "height": box["y"] + box["height"] + 10})
        browser.close()
    img = Image.open(io.BytesIO(shot)).convert("RGB")
    img.save(png, optimize=True)
    if png.stat().st_size > 300_000:     # a palette keeps it sharp at a fraction of the size
        img.quantize(256, method=Image.Quantize.MAXCOVERAGE).save(png, optimize=True)
    print(f"{png}: {png.stat().st_size / 1e3:.0f} kB")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/report-shot"))
    ap.add_argument("--report", type=Path, help="photograph this report.html (no inspections)")
    ap.add_argument("--png", type=Path, default=HERE / "img" / "report.png",
                    help="the picture to write (default: docs/img/report.png)")
    args = ap.parse_args()
    report = args.report
    if report is None:
        runs = args.out / "runs"
        for epoch, scan in scans(args.out / "input").items():
            inspect(scan, epoch, runs)
        report = max((runs / "demo-line" / "2026-02").glob("*/report.html"))
    print(f"{report}: {report.stat().st_size / 1e6:.1f} MB")
    screenshot(report, args.png)


if __name__ == "__main__":
    main()
