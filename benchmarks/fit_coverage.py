"""Coverage of toolkit fit's 95 % confidence intervals on the drivetrain example.

Fits the motor's resistance and torque constant and the load inertia to the test-bench step
response under N seeds of measurement noise (``toolkit.models.drivetrain.calibration.bench``)
and prints, per parameter, in how many fits the true value lies inside the reported interval,
with the binomial band a correct 95 % interval falls in (±1.96 sd of Binomial(N, 0.95))::

    .venv/bin/python benchmarks/fit_coverage.py            # 200 seeds, ~10 s
    .venv/bin/python benchmarks/fit_coverage.py --seeds 1000
"""

from __future__ import annotations

import argparse
import math
import sys
import time

from toolkit.models.drivetrain.calibration.bench import TRUE, coverage


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=200, help="noise seeds (fits)")
    ap.add_argument("--first", type=int, default=1000, help="first seed")
    args = ap.parse_args(argv)
    n = args.seeds
    start = time.perf_counter()
    inside = coverage(range(args.first, args.first + n),
                      progress=lambda k, total: k % 50 == 0 and print(
                          f"fit {k}/{total}", file=sys.stderr, flush=True))
    wall = time.perf_counter() - start
    sd = math.sqrt(n * 0.95 * 0.05)
    print(f"coverage of the 95 % intervals over {n} noise seeds (seeds {args.first}.."
          f"{args.first + n - 1}), {wall:.1f} s for {n} fits")
    print(f"{'parameter':10s} {'true':>8s} {'inside':>7s} {'coverage':>9s}  "
          f"{'band of a correct interval':s}")
    low, high = 100 * (0.95 - 1.96 * sd / n), min(100.0, 100 * (0.95 + 1.96 * sd / n))
    for name, count in inside.items():
        print(f"{name:10s} {TRUE[name]:8.4g} {count:7d} {100 * count / n:8.1f} %  "
              f"{low:.1f}..{high:.1f} %")
    total = sum(inside.values())
    print(f"{'all':10s} {'':8s} {total:7d} {100 * total / (n * len(inside)):8.1f} %  "
          f"(goal: 95 ± 3 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
