"""The calibrated world against the paper, per point (docs/reproduction.md, issue 27):
Fig. 8, which was fitted (plateau within 0.374-0.457, each bin from 0.6 M within 0.05 of
the paper's), and Figs. 9-11, held out (nothing was chosen on them): ours / paper per
point, the α optimum, α = 1 as a share of the best, the γ drops, Fig. 11's convergence
ratios. Reads the CSVs `pushq-learner reproduce` wrote; prints markdown. A figure whose
CSV is absent is skipped. Usage: python3 heldout.py RUN_DIR [BEFORE_DIR]"""
import csv
import os
import sys
from collections import defaultdict

FIG8 = [(0.0, 0.2, 0.024), (0.4, 0.6, 0.124), (0.6, 0.8, 0.314), (0.8, 1.0, 0.378),
        (1.0, 1.2, 0.399), (1.4, 1.6, 0.418), (1.8, 2.0, 0.415)]
FIG9 = {0.06: 0.429, 0.1: 0.417, 0.2: 0.416, 0.5: 0.388, 0.8: 0.307, 1.0: 0.215}
FIG10 = {0.1: 0.346, 0.23: 0.432, 0.3: 0.426, 0.5: 0.420, 0.7: 0.422, 0.9: 0.400, 0.99: 0.341}
FIG11 = {1: 38.0, 2: 7.50, 3: 4.25, 4: 2.60, 5: 2.30, 6: 2.00, 7: 1.90, 8: 1.70, 9: 1.39,
         10: 1.20}


def mean(v):
    return sum(v) / len(v)


def span(v):
    return f"{mean(v):.3f} ({min(v):.3f}–{max(v):.3f})"


def points(path, column):
    """x -> per-seed values of `column` (None where a run did not converge)."""
    out = defaultdict(list)
    for row in csv.DictReader(open(path)):
        x = float(row[next(iter(row))])
        out[x].append(float(row[column]) if row[column] else None)
    return out


def fig8(d):
    rows = list(csv.DictReader(open(os.path.join(d, "fig8.csv"))))
    seeds = [k for k in rows[0] if k.startswith("seed_")]
    print("### Fig. 8 (fitted)\n")
    print("| steps (M) | paper | pushq (min–max over seeds) | gap | within 0.05 |")
    print("|---|---|---|---|---|")
    for a, b, p in FIG8:
        part = [r for r in rows if a * 1e6 < float(r["steps"]) <= b * 1e6]
        per_seed = [mean([float(r[s]) for r in part]) for s in seeds]
        gap = mean(per_seed) - p
        verdict = ("**PASS**" if abs(gap) <= 0.05 else "**FAIL**") if a >= 0.6 else "–"
        print(f"| {a:g}–{b:g} | {p:.3f} | {span(per_seed)} | {gap:+.3f} | {verdict} |")
    tail = rows[len(rows) - (len(rows) + 3) // 4:]
    plateau = [mean([float(r[s]) for r in tail]) for s in seeds]
    ok = 0.3735 <= mean(plateau) <= 0.4565
    print(f"\nPlateau (last 25 % of {float(rows[-1]['steps']) / 1e6:g} M steps): {span(plateau)}, "
          f"{mean(plateau) / 0.415 - 1:+.1%} against 0.415: **{'PASS' if ok else 'FAIL'}** "
          "(0.374–0.457).\n")


def fig9(d, before):
    ours = points(os.path.join(d, "fig9.csv"), "plateau")
    old = points(os.path.join(before, "fig9.csv"), "plateau") if before else {}
    print("### Fig. 9, held out: plateau vs α\n")
    print("| α | paper | pushq | ours / paper | before (old defaults) / paper |")
    print("|---|---|---|---|---|")
    for a in sorted(ours):
        p = FIG9.get(a)
        ratio = f"{mean(ours[a]) / p:.2f}" if p else "–"
        was = f"{mean(old[a]) / p:.2f}" if p and a in old else "–"
        print(f"| {a:g} | {f'{p:.3f}' if p else '–'} | {span(ours[a])} | {ratio} | {was} |")
    best = max(ours, key=lambda a: mean(ours[a]))
    share = mean(ours[1.0]) / mean(ours[best])
    print(f"\nOptimum at α = {best:g} ({mean(ours[best]):.3f}; paper ≈ 0.06, 0.429); "
          f"α = 1 keeps {share:.0%} of the best (paper 52 %).\n")


def fig10(d, before):
    ours = points(os.path.join(d, "fig10.csv"), "plateau")
    old = points(os.path.join(before, "fig10.csv"), "plateau") if before else {}
    print("### Fig. 10, held out: plateau vs γ\n")
    print("| γ | paper | pushq | ours / paper | before / paper |")
    print("|---|---|---|---|---|")
    for g in sorted(set(ours) | set(FIG10)):
        p = FIG10.get(g)
        o = ours.get(g)
        ratio = f"{mean(o) / p:.2f}" if p and o else "–"
        was = f"{mean(old[g]) / p:.2f}" if p and g in old else "–"
        print(f"| {g:g} | {f'{p:.3f}' if p else '–'} | {span(o) if o else '–'} | {ratio} | {was} |")
    mid = mean(ours[0.5])
    for g in (0.1, 0.99):
        print(f"\nγ = {g:g} as a share of γ = 0.5: {mean(ours[g]) / mid:.0%} "
              f"(paper {FIG10[g] / FIG10[0.5]:.0%}).")
    print()


def fig11(d, before):
    ours = points(os.path.join(d, "fig11.csv"), "convergence_step")
    old = points(os.path.join(before, "fig11.csv"), "convergence_step") if before else {}
    print("### Fig. 11, held out: steps to converge vs N\n")
    print("| N | paper (M) | pushq (M) | ours / paper | before / paper |")
    print("|---|---|---|---|---|")
    for n in sorted(ours):
        conv = [c / 1e6 for c in ours[n] if c is not None]
        missing = len(ours[n]) - len(conv)
        p = FIG11[int(n)]
        shown = span(conv) if conv else "–"
        if missing:
            shown += f", {missing} not converged"
        was = [c / 1e6 for c in old.get(n, []) if c is not None]
        print(f"| {int(n)} | {p:g} | {shown} | {mean(conv) / p:.2f} | "
              f"{mean(was) / p:.2f} |" if conv and was else
              f"| {int(n)} | {p:g} | {shown} | {mean(conv) / p if conv else float('nan'):.2f} | – |")
    if 1.0 in ours and 10.0 in ours:
        one = [c for c in ours[1.0] if c is not None]
        ten = [c for c in ours[10.0] if c is not None]
        if one and ten:
            print(f"\nN = 1 / N = 10: {mean(one) / mean(ten):.1f}× (paper 31.6×).")
    print()


def main():
    d = sys.argv[1]
    before = sys.argv[2] if len(sys.argv) > 2 else None
    for name, f in (("fig8", fig8), ("fig9", fig9), ("fig10", fig10), ("fig11", fig11)):
        if os.path.exists(os.path.join(d, f"{name}.csv")):
            f(d) if name == "fig8" else f(d, before)


if __name__ == "__main__":
    main()
