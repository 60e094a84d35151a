"""Issue 27: how often a 3-seed mean of Fig. 8's binned rise misses the paper by more than
the check's tolerance when the world fits exactly, bootstrapped over non-reported seeds.

binnoise.py DIR...   every DIR/*/curve.csv (2,000-step windows) is one seed's run of
                     `train --config calibrated.toml` (seeds.sh; calibrate.sh's s3.5-d2.5-s11/12;
                     the colleague's seeds 13-20). Seeds 1-3 (s1, s2, s3, reported) are printed
                     for the train == reproduce check and left out of everything else.
Per bin from 0.6 M: the seed mean and SD, then, for a 3-seed (and n-seed) mean of seeds
drawn with replacement, re-centred on the paper's value (an exact fit) and not re-centred
(this world as it is), the share that misses ±0.05, the tolerance that a 3-seed mean
keeps about its own mean 95 % of the time, and the seeds a mean needs to miss ≤ 5 %. Plain python3, fixed RNG seed."""
import glob
import os
import random
import statistics
import sys

WINDOW = 2000
BINS = [(0.6, 0.8, 0.314), (0.8, 1.0, 0.378), (1.0, 1.2, 0.399), (1.4, 1.6, 0.418),
        (1.8, 2.0, 0.415)]
TOL = 0.05
DRAWS = 100_000
REPORTED = {1, 2, 3}


def bins(path):
    v = [float(line.split(",")[1]) for line in open(path).read().splitlines()[1:] if line]
    return [sum(v[round(a * 1e6 / WINDOW):round(b * 1e6 / WINDOW)]) / round((b - a) * 1e6 / WINDOW)
            for a, b, _ in BINS]


def seed_of(path):
    return int(os.path.basename(os.path.dirname(path)).rsplit("s", 1)[1])


runs = {}
for d in sys.argv[1:]:
    for p in glob.glob(os.path.join(d, "*", "curve.csv")):
        name = os.path.basename(os.path.dirname(p))
        if d.rstrip("/").endswith("calib") and not name.startswith("s3.5-d2.5-"):
            continue
        runs[seed_of(p)] = bins(p)
for s in sorted(REPORTED & runs.keys()):
    print(f"# seed {s} (reported, train): " + " ".join(f"{x:.4f}" for x in runs[s]))
seeds = sorted(runs.keys() - REPORTED)
print(f"# {len(seeds)} non-reported seeds: {seeds[0]}-{seeds[-1]}")
rng = random.Random(27)
print("bin,paper,seeds,mean,sd,sd_of_3_mean,miss3_exact_fit,miss3_as_is,tol95_3,"
      "miss5_exact,miss10_exact,miss20_exact,seeds_for_5pct_miss_exact,miss5_as_is,miss10_as_is,"
      "seeds_for_5pct_miss_as_is")
for i, (a, b, paper) in enumerate(BINS):
    x = [runs[s][i] for s in seeds]
    mu, sd = statistics.fmean(x), statistics.stdev(x)

    def miss(n, centre):
        shift = paper - mu if centre else 0.0
        k = 0
        for _ in range(DRAWS // max(1, n // 3)):
            m = sum(rng.choice(x) for _ in range(n)) / n + shift
            k += abs(m - paper) > TOL
        return k / (DRAWS // max(1, n // 3))

    devs = sorted(abs(sum(rng.choice(x) for _ in range(3)) / 3 - mu) for _ in range(DRAWS))
    tol95 = devs[int(0.95 * DRAWS)]
    need = next((n for n in range(3, 41) if miss(n, True) <= 0.05), None)
    need_as_is = next((n for n in range(3, 41) if miss(n, False) <= 0.05), None)
    print(f"{a}-{b},{paper},{len(x)},{mu:.4f},{sd:.4f},{sd / 3 ** 0.5:.4f},{miss(3, True):.4f},"
          f"{miss(3, False):.4f},{tol95:.4f},{miss(5, True):.4f},{miss(10, True):.4f},"
          f"{miss(20, True):.4f},{need},{miss(5, False):.4f},{miss(10, False):.4f},{need_as_is}")
