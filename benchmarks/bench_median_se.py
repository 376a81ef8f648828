"""How often a per-degree median passes the 3-sigma alert test on pure noise, with each
standard error of the median: the normal one from the MAD, the distribution-free one from the
order statistics, and the larger of the two (the product, ``geometry/design.py``). Normal noise
of 1 (any unit), no change: every pass is a false alarm; the nominal rate is 0.27 %.

    python benchmarks/bench_median_se.py [--repeats 20000] [--seed 0]
"""
from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=20_000)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    from tunnelclean.geometry.design import _order_se

    rng = np.random.default_rng(a.seed)
    print("| points per degree | sd of the median | MAD SE: median / false alarms | order-statistic "
          "SE | larger of both (product) |")
    print("|---:|---:|---:|---:|---:|")
    for n in (3, 5, 8, 12, 20, 40):
        v = rng.normal(0.0, 1.0, (a.repeats, n))
        med = np.median(v, axis=1)
        mad = 1.2533 * 1.4826 * np.median(np.abs(v - med[:, None]), axis=1) / np.sqrt(n)
        order = _order_se(np.repeat(np.arange(a.repeats), n), v.ravel(), np.full(a.repeats, n))
        cells = [f"{np.median(se):.3f} / {100 * np.mean(np.abs(med) > 3 * se):.2f} %"
                 for se in (mad, order, np.fmax(mad, order))]
        print(f"| {n} | {med.std():.3f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
