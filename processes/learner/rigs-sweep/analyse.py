#!/usr/bin/env python3
"""Frames per rig to 90 % of the headless plateau, from a K-rig learner's curve.csv.
curve.csv's step is the table's steps (all rigs); a rig's frames are step / K. The curve is
smoothed by a centred moving average over W frames per rig (the same for every K, so no
K is favoured by a lag). Usage: analyse.py PLATEAU W DIR:K ..."""
import sys
plateau = float(sys.argv[1]); W = float(sys.argv[2])
for arg in sys.argv[3:]:
    d, k = arg.rsplit(':', 1); k = int(k)
    rows = [l.split(',') for l in open(d + '/curve.csv').read().split('\n')[1:] if l]
    pts = [(int(s) / k, float(r)) for s, r in rows]
    prev = 0
    # Each point holds the window's steps since the previous point.
    xs, ws, rs = [], [], []
    for s, r in pts:
        xs.append(s); ws.append(s - prev); rs.append(r); prev = s
    def ma(i):
        lo, hi = xs[i] - W / 2, xs[i] + W / 2
        num = den = 0.0
        for x, w, r in zip(xs, ws, rs):
            if lo < x <= hi:
                num += w * r; den += w
        return num / den if den else float('nan')
    hit = None
    for i, x in enumerate(xs):
        if x - W / 2 < 0 or x + W / 2 > xs[-1]:
            continue
        if ma(i) >= 0.9 * plateau:
            hit = x; break
    n = len(pts); tail = pts[3 * n // 4:]
    last = sum(r for _, r in tail) / max(1, len(tail))
    print(f"{d}: K={k} frames/rig={xs[-1]:.0f} to-90%={hit} last-quarter={last:.4f} ({last/plateau*100:.1f} % of {plateau})")
