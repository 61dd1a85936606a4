"""Figure 4: the opacity of one segment, exact against the 1-D arithmetic-mean table.

Left: the slides' examples (transparencies 0.4, 0.6, 0.3, 0.2 and 0.4, 0.5, 0.6, 0.4 over
four blocks of one segment): exact pre-integration takes the geometric mean of the
transparencies, the 1-D table the arithmetic mean; the wrong product is shown too.
Right: the 1-D table's opacity error against exact pre-integration as a function of the
segment's optical depth, for a segment across a ramp of kappa from 0 to kappa_max.
All numbers go through the project's own classifier (tables and textures).
Writes results/fig_segment_opacity/.
"""
import sys
import types

import numpy as np

import figlib as F
from preint.classify import MODES
from preint.tf import TransferFunction


def alpha(mode, tf, n, d, s_f, s_b):
    cls = MODES[mode](types.SimpleNamespace(tf=tf, data=np.zeros((2, 2, 2), np.float32)), n, d)
    return float(cls.segment(F.mi.Float(s_f), F.mi.Float(s_b))[1][0])


def blocks_tf(trans, d, eps=1e-6):
    kap = [-np.log(t) / d for t in trans]
    pts, ext = [0.0], [kap[0]]
    edges = [0.2, 0.4, 0.6, 0.8, 1.0]
    for i, k in enumerate(kap):
        pts += [edges[i] + (eps if i else 1e-6), edges[i + 1]]
        ext += [k, k]
    return TransferFunction(pts, [[1, 1, 1]] * len(pts), ext)


def main():
    out = F.out_dir("segment_opacity")
    examples = {}
    for trans in ((0.4, 0.6, 0.3, 0.2), (0.4, 0.5, 0.6, 0.4)):
        tf = blocks_tf(trans, 1.0)
        examples[str(trans)] = {
            "exact (preint_nosa opacity, no table)": alpha("preint_nosa", tf, 4096, 1.0, 0.2, 1.0),
            "full 2-D table (N = 1024)": alpha("preint", tf, 1024, 1.0, 0.2, 1.0),
            "1-D arithmetic-mean table (N = 4096)": alpha("preint_1d", tf, 4096, 1.0, 0.2, 1.0),
            "geometric mean, by hand": 1 - float(np.prod(trans)) ** 0.25,
            "arithmetic mean, by hand": 1 - float(np.mean(trans)),
            "product (wrong)": 1 - float(np.prod(trans))}
    taus = np.geomspace(0.01, 20, 40)
    rows = []
    for tau in taus:   # kappa ramps 0 -> kappa_max across the segment: optical depth tau
        d = 1.0
        tf = TransferFunction([0, 1], [[1, 1, 1]] * 2, [0, 2 * tau / d])
        exact = 1 - np.exp(-tau)
        rows.append({"tau": float(tau), "exact": float(exact),
                     "full2d": alpha("preint", tf, 256, d, 0.0, 1.0),
                     "mean1d": alpha("preint_1d", tf, 4096, d, 0.0, 1.0)})
    fig, ax = F.plt.subplots(1, 2, figsize=(11, 4))
    names = list(next(iter(examples.values())))
    x = np.arange(len(examples))
    for k, name in enumerate(names):
        ax[0].bar(x + (k - 2.5) * 0.13, [examples[e][name] for e in examples], 0.13, label=name)
    ax[0].set_xticks(x, [f"T = {e}" for e in examples], fontsize=8)
    ax[0].set_ylabel("segment opacity α")
    ax[0].legend(fontsize=7)
    ax[0].set_ylim(0.4, 1.0)
    ax[0].set_title("the slides' examples through the project's tables")
    ax[1].semilogx(taus, [r["mean1d"] - r["exact"] for r in rows], label="1-D arithmetic mean − exact")
    ax[1].semilogx(taus, [r["full2d"] - r["exact"] for r in rows], label="full 2-D table − exact")
    ax[1].set_xlabel("optical depth of the segment τ (κ ramps 0 → 2τ/d)")
    ax[1].set_ylabel("opacity error")
    ax[1].legend(fontsize=8)
    ax[1].set_title("1-D table opacity error against optical depth")
    fig.tight_layout()
    fig.savefig(f"{out}/figure.png", dpi=110)
    worst = max(rows, key=lambda r: abs(r["mean1d"] - r["exact"]))
    F.save_json({"examples": examples, "ramp": rows, "worst_1d_error": worst}, f"{out}/numbers.json")
    F.log(f"[fig_segment_opacity] examples {examples}; worst 1-D error {worst}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
