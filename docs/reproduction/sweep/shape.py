"""Per configuration of a sweep CSV (analyse.py's output): the mean take-off over the
seeds that learned, and the shape error of the seed-mean rise, the squared distance
between (mean over 0.4-0.6, 0.6-0.8, 0.8-1.0 M steps) / mean plateau and Fig. 8's
(0.30, 0.76, 0.91). A configuration where some seed did not learn gets no shape error.
Usage: python3 shape.py sweep.csv [more.csv ...]"""
import csv
import sys
from collections import defaultdict

FIG8 = (0.124 / 0.415 * 1.0, 0.314 / 0.415, 0.378 / 0.415)  # 0.30, 0.76, 0.91
runs = defaultdict(list)
for path in sys.argv[1:]:
    for row in csv.DictReader(open(path)):
        runs[row["config"]].append(row)


def key(name):
    st, dz = name[4:].split("-dz")
    return float(st), float(dz)


print("config,seeds,learned,plateau,takeoff_M,shape_error")
for name in sorted(runs, key=key):
    rows = runs[name]
    takeoffs = [float(r["takeoff_M"]) for r in rows if r["takeoff_M"]]
    plateau = sum(float(r["plateau"]) for r in rows) / len(rows)
    takeoff = f"{sum(takeoffs) / len(takeoffs):.2f}" if takeoffs else ""
    shape = ""
    if len(takeoffs) == len(rows):
        rise = [sum(float(r[c]) for r in rows) / len(rows) / plateau
                for c in ("r_0.4_0.6", "r_0.6_0.8", "r_0.8_1.0")]
        shape = f"{sum((a - b) ** 2 for a, b in zip(rise, FIG8)):.3f}"
    print(f"{name},{len(rows)},{len(takeoffs)},{plateau:.3f},{takeoff},{shape}")
