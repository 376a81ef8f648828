"""Where one denoise run spends its time: cProfile of ``tunnelclean.denoise`` on one cloud,
the functions with the most cumulative time.

    .venv/bin/python benchmarks/profile_denoise.py [--cloud ../shared/data/real/moshnet-1-1.laz]
        [--method unrolled] [--model tunnel-unrolled] [--threads 1] [--top 25]

Prints the run's stage times and the profile (cumulative seconds; the profiler adds its own
overhead, so read the shares, not the absolute seconds).
"""
from __future__ import annotations

import argparse
import cProfile
import pstats
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cloud", type=Path,
                    default=ROOT.parent / "shared" / "data" / "real" / "moshnet-1-1.laz")
    ap.add_argument("--method", default="unrolled")
    ap.add_argument("--model", default="tunnel-unrolled")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--top", type=int, default=25)
    a = ap.parse_args()

    import torch

    from tunnelclean.denoise import denoise
    from tunnelclean_schemas.denoise import DenoiseParams

    torch.set_num_threads(a.threads)
    with tempfile.TemporaryDirectory() as out:
        p = DenoiseParams(input=a.cloud, out=Path(out) / "o", method=a.method, model=a.model)
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        s = denoise(p)
        prof.disable()
        wall = time.perf_counter() - t0
    print(f"{a.cloud.name}, {a.method}:{a.model}, {a.threads} thread(s): {wall:.1f} s under the "
          "profiler; stages (s): " + ", ".join(f"{k} {v:.2f}" for k, v in s["timings_s"].items()))
    pstats.Stats(prof).sort_stats("cumulative").print_stats(a.top)


if __name__ == "__main__":
    main()
