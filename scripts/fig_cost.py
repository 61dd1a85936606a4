"""Figure 6: the cost of quality, per mode, at equal error.

Reads the benchmark's equal-quality case (results/bench/quality.json, written by
scripts/bench.py: the CT head and the walnut with the comb TF) and tabulates, per volume
and mode, the step,
frame time and samples per second at which it reaches fixed errors (log-log
interpolation of its measured error-vs-step curve).  Writes results/fig_cost/.
"""
import json
import os
import sys

import numpy as np

import figlib as F

#: errors down to what the cell-aligned cubic pieces reach at one voxel (1e-4 - 4e-4)
LEVELS = (0.02, 0.005, 0.001, 0.0003)


def at_error(rows, target):
    for a, b in zip(rows, rows[1:]):
        if a["rel_rmse"] >= target >= b["rel_rmse"]:
            f = np.log(a["rel_rmse"] / target) / np.log(a["rel_rmse"] / b["rel_rmse"])
            lerp = lambda key: float(np.exp(np.log(a[key]) + f * np.log(b[key] / a[key])))
            return lerp("step"), lerp("seconds")
    return None, None


def main():
    src = os.path.join(F.RESULTS, "bench", "quality.json")
    if not os.path.isfile(src):
        F.fail(f"needs {src}: run python scripts/bench.py --only quality --write first; nothing written")
    out = F.out_dir("cost")
    with open(src) as f:
        subjects = json.load(f)["subjects"]
    table, md = [], []
    fig, axes = F.plt.subplots(1, len(subjects), figsize=(6 * len(subjects), 4), squeeze=False)
    for ax, (subject, q) in zip(axes[0], subjects.items()):
        res = int(q["pixels"].split("x")[0])
        rows_of = []
        for mode, rows in q["curves"].items():
            for level in LEVELS:
                step, secs = at_error(rows, level)
                rows_of.append({"volume": subject, "mode": mode, "rel_rmse": level, "step_voxels": step,
                                "seconds": secs})
        table += rows_of
        lines = ["| mode | " + " | ".join(f"time at {100 * lv:g} % [ms] (step)" for lv in LEVELS) + " |",
                 "|---|" + "---|" * len(LEVELS)]
        for mode in q["curves"]:
            cells = []
            first = q["curves"][mode][0]             # the largest step
            for level in LEVELS:
                r = next(x for x in rows_of if x["mode"] == mode and x["rel_rmse"] == level)
                if r["seconds"] is not None:
                    cells.append(f"{1e3 * r['seconds']:.0f} ({r['step_voxels']:.2f})")
                elif first["rel_rmse"] < level:      # below it already at the largest step
                    cells.append(f"<= {1e3 * first['seconds']:.0f} (below at {first['step']:g})")
                else:
                    cells.append("not reached")
            lines.append(f"| {mode} | " + " | ".join(cells) + " |")
        timed = q.get("timed_pixels", q["pixels"])
        md += [f"Cost of quality on the {q['scene']}: error at {res}² pixels, frame time at {timed} "
               f"(from results/bench/quality.json):", ""] + lines + [""]
        for mode, rows in q["curves"].items():
            ax.loglog([r["seconds"] for r in rows], [r["rel_rmse"] for r in rows], "o-", ms=3, label=mode)
        for lv in LEVELS:
            ax.axhline(lv, color="grey", lw=0.5)
        ax.set_xlabel(f"frame time at {timed} [s]"), ax.set_ylabel("relative RMSE vs fine-step reference")
        ax.set_title(f"error against time, {subject}, comb TF", fontsize=9)
        ax.legend(fontsize=8)
    md = "\n".join(md)
    with open(f"{out}/table.md", "w") as f:
        f.write(md)
    fig.tight_layout()
    fig.savefig(f"{out}/figure.png", dpi=110)
    F.save_json(table, f"{out}/numbers.json")
    F.log(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
