"""calibration.png for issue 27 (docs/reproduction.md): the RMS loss over stage A's grid and
stage B's refinement (darker is smaller, the calibrated pair ringed), and the calibrated pair's
Fig. 8 curve (seed mean of 20 k-step means, blue) against the paper's bins (red) and the old
default's (3 cells, 1 step; grey). Needs Pillow: target/pyenv/bin/python plot.py RUNS OUT.png"""
import os
import sys

from PIL import Image, ImageDraw, ImageFont

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import loss as L  # noqa: E402

root, out = sys.argv[1], sys.argv[2]
rows = L.summary(L.read_runs(root))
by = {(r["step_cells"], r["dz_steps"]): r for r in rows}
best = min(rows, key=lambda r: r["loss"])
font = ImageFont.load_default()
img = Image.new("RGB", (1500, 500), "white")
g = ImageDraw.Draw(img)


def colour(rms, lo, hi):
    t = min(max((rms - lo) / (hi - lo), 0.0), 1.0) ** 0.5
    return tuple(int(30 + 225 * t) for _ in range(3))


def heatmap(x0, y0, steps, dzs, title, digits=3):
    cw, ch = 380 // len(dzs), 380 // len(steps)
    vals = [by[(s, d)]["loss"] ** 0.5 for s in steps for d in dzs if (s, d) in by]
    lo, hi = min(vals), max(vals)
    g.text((x0, y0 - 40), title, fill="black", font=font)
    for i, s in enumerate(steps):
        g.text((x0 - 45, y0 + i * ch + ch // 2 - 5), f"{s:g} c", fill="black", font=font)
        for j, d in enumerate(dzs):
            box = (x0 + j * cw, y0 + i * ch, x0 + (j + 1) * cw - 1, y0 + (i + 1) * ch - 1)
            r = by.get((s, d))
            if r is None:
                g.rectangle(box, outline="grey")
                continue
            rms = r["loss"] ** 0.5
            c = colour(rms, lo, hi)
            g.rectangle(box, fill=c)
            g.text((box[0] + 3, box[1] + ch // 2 - 5), f"{rms:.{digits}f}",
                   fill="white" if c[0] < 140 else "black", font=font)
            if r is best:
                g.rectangle(box, outline="red", width=3)
    for j, d in enumerate(dzs):
        g.text((x0 + j * cw + 3, y0 + len(steps) * ch + 5), f"{d:g}", fill="black", font=font)
    g.text((x0 + 100, y0 + len(steps) * ch + 22), "dead zone (steps); rows: step (cells)",
           fill="black", font=font)


a_steps = [2.0, 2.5, 3.0, 3.5, 4.0]
a_dzs = [0.5 * i for i in range(9)]
heatmap(60, 60, a_steps, a_dzs, "stage A: RMS gap to Fig. 8's bins (seeds 11, 12)")
s0, d0 = best["step_cells"], best["dz_steps"]
b_steps = sorted({s for s, d in by if abs(s - s0) <= 0.5 + 1e-9 and (s * 8) % 1 == 0})
b_dzs = sorted({d for s, d in by if abs(d - d0) <= 0.75 + 1e-9 and (d * 4) % 1 == 0})
heatmap(540, 60, b_steps, b_dzs, f"stage B: refinement (best {best['pair']}, RMS "
        f"{best['loss'] ** 0.5:.4f}, ringed)", digits=4)

# The curve panel: 20 k-step means over 0-2 M steps, reward 0-0.55.
x0, y0, w, h = 1010, 60, 460, 380
g.rectangle((x0, y0, x0 + w, y0 + h), outline="black")


def px(m, r):
    return x0 + m / 2.0 * w, y0 + h - r / 0.55 * h


for r in (0.1, 0.2, 0.3, 0.4, 0.5):
    g.text((x0 - 30, px(0, r)[1] - 5), f"{r:.1f}", fill="black", font=font)
for m in (0.5, 1.0, 1.5, 2.0):
    g.text((px(m, 0)[0] - 10, y0 + h + 5), f"{m:g} M", fill="black", font=font)


def curve(pair, fill):
    vs = []
    for seed in (11, 12):
        path = os.path.join(root, f"{pair}-s{seed}", "curve.csv")
        if os.path.exists(path):
            vs.append([float(x.split(",")[1]) for x in open(path).read().splitlines()[1:] if x])
    n = min(len(v) for v in vs)
    mean = [sum(v[i] for v in vs) / len(vs) for i in range(n)]
    pts = [px((k + 1) * 0.02, sum(mean[k * 10:(k + 1) * 10]) / 10) for k in range(min(100, n // 10))]
    g.line(pts, fill=fill, width=2)


if os.path.exists(os.path.join(root, "s3-d1-s11")):
    curve("s3-d1", (150, 150, 150))
curve(best["pair"], (30, 90, 200))
for a, b, p in L.FIG8:
    g.line([px(a, p), px(b, p)], fill=(220, 30, 30), width=4)
g.text((x0, y0 - 40), f"Fig. 8: paper's bins (red), {best['pair']} (blue), old default s3-d1 (grey)",
       fill="black", font=font)
img.save(out)
print(f"wrote {out}")
