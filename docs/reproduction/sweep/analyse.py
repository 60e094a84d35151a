"""Take-off of each run in a sweep folder: the plateau (mean of the last 25 % of
curve.csv), the step at which the 100 k-step moving average first reaches half of it
(take-off) and 90 % of it (convergence), and the means over 0.4-0.6, 0.6-0.8 and
0.8-1.0 M steps that Fig. 8 reports. Prints CSV."""
import glob
import os
import sys

SPAN = 50  # windows of 2,000 steps: 100 k steps


def first_reach(v, target):
    s = sum(v[:SPAN])
    for end in range(SPAN, len(v) + 1):
        if end > SPAN:
            s += v[end - 1] - v[end - 1 - SPAN]
        if s / SPAN >= target:
            return end * 2000 / 1e6
    return None


def mean(v, a, b):
    part = v[int(a / 0.002):int(b / 0.002)]
    return sum(part) / len(part)


print("config,seed,plateau,takeoff_M,converged_M,r_0.4_0.6,r_0.6_0.8,r_0.8_1.0")
for path in sorted(glob.glob(os.path.join(sys.argv[1], "*", "curve.csv"))):
    run = os.path.basename(os.path.dirname(path))
    name, seed = run.rsplit("-s", 1)
    v = [float(l.split(",")[1]) for l in open(path).read().splitlines()[1:] if l]
    tail = v[len(v) - (len(v) + 3) // 4:]
    plateau = sum(tail) / len(tail)
    learned = plateau >= 0.1
    half = first_reach(v, 0.5 * plateau) if learned else None
    conv = first_reach(v, 0.9 * plateau) if learned else None
    fmt = lambda x: "" if x is None else f"{x:.2f}"
    print(f"{name},{seed},{plateau:.3f},{fmt(half)},{fmt(conv)},"
          f"{mean(v, 0.4, 0.6):.3f},{mean(v, 0.6, 0.8):.3f},{mean(v, 0.8, 1.0):.3f}")
