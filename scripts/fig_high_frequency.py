"""Figure 2: high-frequency TFs raise the sampling rate post-classification needs.

The CT head at 64 slices and at 10x more (640), post and pre-integrated, with a
low-frequency (smooth) and a high-frequency (comb) TF; and, from a sweep of slice counts,
how many slices each needs to reach a fixed error (relative RMSE 2 %) against the
fine-step reference.  Writes results/fig_high_frequency/.
"""
import sys

import numpy as np

import figlib as F

TARGET = 0.02
SWEEP = [32, 45, 64, 90, 128, 181, 256, 362, 512, 724, 1024]


def slices_needed(rows):
    """Log-log interpolation of the slice count where rel. RMSE crosses TARGET."""
    for a, b in zip(rows, rows[1:]):
        if a["rel_rmse"] >= TARGET >= b["rel_rmse"]:
            f = np.log(a["rel_rmse"] / TARGET) / np.log(a["rel_rmse"] / b["rel_rmse"])
            return float(np.exp(np.log(a["slices"]) + f * np.log(b["slices"] / a["slices"])))
    return None if rows[-1]["rel_rmse"] > TARGET else float(rows[0]["slices"])


def main(res=128):
    out = F.out_dir("high_frequency")
    tfs = {"low frequency (smooth)": F.write_tf(f"{out}/smooth.json", **F.SMOOTH),
           "high frequency (comb)": f"{F.TF_DIR}/comb.json"}
    vol, view = "headsq", "y"
    summary, sweeps = {}, {}
    fig, axes = F.plt.subplots(2, 4, figsize=(12, 4.6))
    for r, (tf_label, tf) in enumerate(tfs.items()):
        F.log(f"[fig_high_frequency] {tf_label}: reference ...")
        ref = F.reference(vol, tf, res, view).image
        for c, (mode, slices) in enumerate([("post", 64), ("post", 640), ("preint", 64), ("preint", 640)]):
            img, _ = F.render(vol, tf, mode, F.step_for_slices(vol, tf, view, slices), res, view, table_size=1024)
            m = F.errors(img, ref)
            axes[r, c].imshow(F.to_display(img))
            axes[r, c].set_title(f"{tf_label}\n{mode}, {slices} slices: PSNR {m['psnr']:.1f} dB, "
                                 f"ꟻLIP {m['flip']:.4f}", fontsize=7)
            axes[r, c].set_axis_off()
        for mode in ("post", "preint"):
            rows = []
            for slices in SWEEP:
                img, secs = F.render(vol, tf, mode, F.step_for_slices(vol, tf, view, slices), res, view,
                                     table_size=1024)
                rows.append({"slices": slices, "rel_rmse": F.metrics.rel_rmse(img, ref), "seconds": secs})
            sweeps[(tf_label, mode)] = rows
            summary[f"{tf_label}, {mode}"] = slices_needed(rows)
    fig.tight_layout()
    fig.savefig(f"{out}/images.png", dpi=100)
    fig, ax = F.plt.subplots(figsize=(6, 4))
    for (tf_label, mode), rows in sweeps.items():
        ax.loglog([r["slices"] for r in rows], [r["rel_rmse"] for r in rows], "o-" if mode == "preint" else "s--",
                  label=f"{mode}, {tf_label}", ms=3)
    ax.axhline(TARGET, color="grey", lw=0.8)
    ax.set_xlabel("slices across the depth")
    ax.set_ylabel("relative RMSE vs fine-step reference")
    ax.legend(fontsize=7)
    ax.set_title(f"CT head: error against slice count (grey: {TARGET:.0%})", fontsize=9)
    fig.tight_layout()
    fig.savefig(f"{out}/sweep.png", dpi=110)
    F.save_json({"target_rel_rmse": TARGET, "slices_needed": summary,
                 "sweeps": {f"{k[0]}, {k[1]}": v for k, v in sweeps.items()}}, f"{out}/numbers.json")
    F.log(f"[fig_high_frequency] slices needed for {TARGET:.0%}: {summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
