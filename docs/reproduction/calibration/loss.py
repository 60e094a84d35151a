"""Issue 27's calibration loss (docs/reproduction.md, "Calibration on the whole of Fig. 8").

loss.py RUNS               one row a pair: seed-mean bins, plateau, loss, RMS, per-seed loss
loss.py RUNS --runs        one row a run
loss.py RUNS --refine      the stage-B grid (STEPS=..., DZS=...) around the smallest loss
loss.py --old SWEEP.csv    the cross-check on the old sweep (seeds 1-4): its partial loss

RUNS holds calibrate.sh's <pair>-s<seed>/curve.csv (2,000-step windows). The loss is
(1/7) sum over Fig. 8's seven bins of (ours - paper)^2, ours the seed mean, every bin
weight 1. The partial loss uses the five bins the old sweep kept (0.4-1.0 M, and its
plateau over the last 25 % for 1.4-1.6 and 1.8-2.0 M). Plain python3, no packages."""
import csv
import glob
import os
import sys
from collections import defaultdict

# (start M, end M, paper) as in pushq_reproduce::paper::FIG8
FIG8 = [(0.0, 0.2, 0.024), (0.4, 0.6, 0.124), (0.6, 0.8, 0.314), (0.8, 1.0, 0.378),
        (1.0, 1.2, 0.399), (1.4, 1.6, 0.418), (1.8, 2.0, 0.415)]
PAPER = [p for _, _, p in FIG8]
WINDOW_M = 0.002
CELL_MM = 764 * 0.185 / 193
# bins 1-3 (0.4-1.0 M) and the plateau standing in for 5, 6 (1.4-1.6, 1.8-2.0 M)
PARTIAL_PAPER = [0.124, 0.314, 0.378, 0.418, 0.415]


def bins(v):
    return [sum(v[round(a / WINDOW_M):round(b / WINDOW_M)]) / round((b - a) / WINDOW_M)
            for a, b, _ in FIG8]


def plateau(v):
    tail = v[len(v) - (len(v) + 3) // 4:]
    return sum(tail) / len(tail)


def loss(m):
    return sum((a - b) ** 2 for a, b in zip(m, PAPER)) / len(PAPER)


def partial(m, plat):
    ours = [m[1], m[2], m[3], plat, plat]
    return sum((a - b) ** 2 for a, b in zip(ours, PARTIAL_PAPER)) / len(ours)


def key(pair):
    s, d = pair[1:].split("-d")
    return float(s), float(d)


def read_runs(root):
    runs = defaultdict(dict)
    for path in glob.glob(os.path.join(root, "s*-d*-s*", "curve.csv")):
        pair, seed = os.path.basename(os.path.dirname(path)).rsplit("-s", 1)
        v = [float(line.split(",")[1]) for line in open(path).read().splitlines()[1:] if line]
        if len(v) * WINDOW_M < FIG8[-1][1]:
            sys.exit(f"loss.py: {path} ends at {len(v) * WINDOW_M} M steps, the loss needs 2.0 M")
        runs[pair][int(seed)] = (bins(v), plateau(v))
    if not runs:
        sys.exit(f"loss.py: no <pair>-s<seed>/curve.csv under {root}")
    return runs


def summary(runs):
    rows = []
    for pair in sorted(runs, key=key):
        seeds = runs[pair]
        n = len(seeds)
        m = [sum(b[i] for b, _ in seeds.values()) / n for i in range(len(FIG8))]
        plat = sum(p for _, p in seeds.values()) / n
        s, d = key(pair)
        rows.append(dict(pair=pair, step_cells=s, dz_steps=d,
                         step_mm=round(s * CELL_MM, 4), dz_mm=round(d * s * CELL_MM, 4),
                         seeds=" ".join(str(k) for k in sorted(seeds)), plateau=plat, m=m,
                         loss=loss(m), partial=partial(m, plat),
                         per_seed={k: loss(b) for k, (b, _) in sorted(seeds.items())}))
    return rows


def main():
    args = sys.argv[1:]
    if args[:1] == ["--old"]:
        old = defaultdict(list)
        for row in csv.DictReader(open(args[1])):
            old[row["config"]].append(row)
        print("config,seeds,plateau,partial_loss,partial_rms")
        for name, rows in old.items():
            n = len(rows)
            m = [None] + [sum(float(r[c]) for r in rows) / n
                          for c in ("r_0.4_0.6", "r_0.6_0.8", "r_0.8_1.0")]
            plat = sum(float(r["plateau"]) for r in rows) / n
            p = partial(m, plat)
            print(f"{name},{n},{plat:.3f},{p:.5f},{p ** 0.5:.4f}")
        return
    runs = read_runs(args[0])
    if "--runs" in args:
        print("pair,seed,plateau," + ",".join(f"m_{a}_{b}" for a, b, _ in FIG8) + ",loss")
        for pair in sorted(runs, key=key):
            for seed, (b, p) in sorted(runs[pair].items()):
                print(f"{pair},{seed},{p:.4f}," + ",".join(f"{x:.4f}" for x in b)
                      + f",{loss(b):.6f}")
        return
    rows = summary(runs)
    if "--refine" in args:
        best = min(rows, key=lambda r: r["loss"])
        s, d = best["step_cells"], best["dz_steps"]
        steps = [s + 0.125 * i for i in range(-4, 5) if s + 0.125 * i > 0]
        dzs = [d + 0.25 * i for i in range(-3, 4) if 0 <= d + 0.25 * i <= 4]
        print("STEPS=\"" + " ".join(f"{x:g}" for x in steps) + "\" DZS=\""
              + " ".join(f"{x:g}" for x in dzs) + "\"")
        return
    print("pair,step_cells,dz_steps,step_mm,dz_mm,seeds,plateau,"
          + ",".join(f"m_{a}_{b}" for a, b, _ in FIG8)
          + ",loss,rms,partial_loss,loss_per_seed")
    for r in rows:
        print(f"{r['pair']},{r['step_cells']:g},{r['dz_steps']:g},{r['step_mm']},{r['dz_mm']},"
              f"{r['seeds']},{r['plateau']:.4f}," + ",".join(f"{x:.4f}" for x in r["m"])
              + f",{r['loss']:.6f},{r['loss'] ** 0.5:.4f},{r['partial']:.6f},"
              + " ".join(f"{k}:{v:.6f}" for k, v in r["per_seed"].items()))


if __name__ == "__main__":
    main()
