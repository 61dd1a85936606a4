"""Figure 3: convergence order of every mode, low- and high-frequency TF.

Error (relative RMSE against the fine-step quadrature) against step size, log-log, on
Marschner-Lobb 41³ with a smooth and a comb TF; slopes fitted over steps 4 to 0.71
voxels (FIT): below that pre-integration reaches the floor set by the table resolution
(1024 entries) and the reference (voxel/128), about 1e-3 for the comb, 1e-5 for the
smooth TF, and the error no longer follows a power of the step.  Etiene, Kirby & Silva (2013) predict second order for pre-integration with
self-attenuation and first order when self-attenuation inside a segment is neglected
(and for the usual Riemann-sum post-classification).  Writes results/fig_convergence/.
"""
import sys

import numpy as np

import figlib as F

MODES = ("post", "pre", "preint", "preint_nosa", "preint_1d")
STEPS = [4, 2.83, 2, 1.41, 1, 0.71, 0.5, 0.35, 0.25, 0.177, 0.125]
FIT = slice(0, 6)   # steps 4 .. 0.71


def main(res=48):
    out = F.out_dir("convergence")
    tfs = {"smooth TF": F.write_tf(f"{out}/smooth.json", **F.SMOOTH), "comb TF": f"{F.TF_DIR}/comb.json"}
    vol, view = "ml41", "z"
    data = {}
    fig, axes = F.plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, (label, tf) in zip(axes, tfs.items()):
        F.log(f"[fig_convergence] {label}: references ...")
        sc, _ = F.axis_scene(vol, tf, {"type": "preint"}, res, view)
        ref = F.references.fine_step_image(sc, h_voxels=1 / 128).image
        med = F.medium_of(sc)
        ref_pre = F.references.fine_step_image(sc, h_voxels=1 / 128, field="preclassified",
                                               tf_table=F.preint.tables.get_table("tf", med.tf, 1024)).image
        data[label] = {}
        for mode in MODES:
            errs = []
            for st in STEPS:
                img, _ = F.render(vol, tf, mode, st, res, view, table_size=1024, ert_threshold=0.0)
                errs.append(F.metrics.rel_rmse(img, ref_pre if mode == "pre" else ref))
            slope = float(np.polyfit(np.log(STEPS[FIT]), np.log(errs[FIT]), 1)[0])
            data[label][mode] = {"steps": STEPS, "rel_rmse": errs, "fitted_order": slope,
                                 "fit_steps": STEPS[FIT]}
            ax.loglog(STEPS, errs, "o-", ms=3, label=f"{mode}: order {slope:.2f}")
        ax.set_xticks(STEPS[::2], [f"{s:g}" for s in STEPS[::2]])
        ax.minorticks_off()
        ax.set_xlabel("step [voxels]")
        ax.set_ylabel("relative RMSE vs fine-step reference")
        ax.set_title(f"Marschner-Lobb 41³, {label}")
        ax.invert_xaxis()
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(f"{out}/figure.png", dpi=110)
    F.save_json(data, f"{out}/numbers.json")
    F.log("[fig_convergence] orders: " + str({k: {m: round(v["fitted_order"], 2) for m, v in d.items()}
                                              for k, d in data.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
