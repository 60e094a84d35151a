"""Issue 27: curve_stats' CSV (stdin) as one row a run with the plateau against the same
seed's q run (<dir>/q-s<seed>, or --q DIR holding q-s<seed>), and the two checks:
converged within 240 k real steps, plateau within 3 % of q's. Plain python3."""
import csv
import os
import sys

qdir = sys.argv[sys.argv.index("--q") + 1] if "--q" in sys.argv else None
rows = list(csv.DictReader(sys.stdin))
q = {}
for r in rows:
    name = os.path.basename(r["run"])
    if name.startswith("q-s"):
        q[(os.path.dirname(r["run"]), name[3:])] = float(r["plateau"])
print("run,seed,steps,plateau,q_plateau,vs_q_pct,convergence_step,conv_le_240k,within_3pct")
for r in rows:
    name = os.path.basename(r["run"])
    if name.startswith("q-s"):
        continue
    setting, seed = name.rsplit("-s", 1)
    qp = q.get((qdir or os.path.dirname(r["run"]), seed))
    p = float(r["plateau"])
    conv = r["convergence_step"]
    ok_c = conv != "none" and int(conv) <= 240_000
    rel = "" if qp is None else f"{100 * (p / qp - 1):+.1f}"
    ok_p = "" if qp is None else str(p >= 0.97 * qp)
    print(f"{setting},{seed},{r['steps']},{p:.4f},{'' if qp is None else f'{qp:.4f}'},{rel},"
          f"{conv},{ok_c},{ok_p}")
