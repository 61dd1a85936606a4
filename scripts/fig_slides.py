"""Figure 1: the slides' four-way comparison, measured.

128 slices pre-classified, 128 and 284 slices post-classified, 128 slices pre-integrated
("slices" = samples across the volume's depth along an orthographic view), on the real
CT head (../shared/data/headsq.nrrd, a sharp skin/bone TF) and on Marschner-Lobb (comb TF),
each beside its ꟻLIP error map against the fine-step reference, with PSNR and ꟻLIP.
Writes results/fig_slides/.
"""
import os
import sys

import numpy as np

import figlib as F

CASES = [("headsq", "ct_skin_bone.json", "y", "CT head, skin/bone TF"),
         ("ml64", "comb.json", "z", "Marschner-Lobb 64³, comb TF")]
CONFIGS = [("pre", 128), ("post", 128), ("post", 284), ("preint", 128)]


def main(res=160):
    F.require(os.path.join(F.SHARED, "headsq.nrrd"))        # the first case is the CT head
    out = F.out_dir("slides")
    results = {}
    fig, axes = F.plt.subplots(2 * len(CASES), len(CONFIGS), figsize=(3.0 * len(CONFIGS), 5.6 * len(CASES)))
    for row, (vol, tf_name, view, title) in enumerate(CASES):
        tf = f"{F.TF_DIR}/{tf_name}"
        F.log(f"[fig_slides] {title}: reference ...")
        ref = F.reference(vol, tf, res, view).image
        results[title] = {}
        for col, (mode, slices) in enumerate(CONFIGS):
            step = F.step_for_slices(vol, tf, view, slices)
            img, secs = F.render(vol, tf, mode, step, res, view, table_size=1024)
            m = F.errors(img, ref)
            _, flip_map = F.metrics.flip(img, ref)
            results[title][f"{mode} {slices}"] = dict(m, step_voxels=step, seconds=secs)
            F.mi.Bitmap((F.to_display(img) * 255 + 0.5).astype(np.uint8)).write(
                f"{out}/{vol}_{mode}_{slices}.png")
            ax, axe = axes[2 * row, col], axes[2 * row + 1, col]
            ax.imshow(F.to_display(img))
            ax.set_title(f"{slices} slices {mode}\nPSNR {m['psnr']:.1f} dB, ꟻLIP {m['flip']:.4f}", fontsize=9)
            axe.imshow(flip_map)
            axe.set_title("ꟻLIP error map", fontsize=8)
            for a in (ax, axe):
                a.set_axis_off()
        axes[2 * row, 0].text(-0.08, 0.5, title, transform=axes[2 * row, 0].transAxes, rotation=90,
                              va="center", ha="right", fontsize=10)
    fig.tight_layout()
    fig.savefig(f"{out}/figure.png", dpi=100)
    claims = {}
    for title, r in results.items():
        pi, p284 = r["preint 128"], r["post 284"]
        claims[title] = {"preint_128_at_least_as_good_as_post_284":
                         bool(pi["psnr"] >= p284["psnr"] and pi["flip"] <= p284["flip"]),
                         "psnr": [pi["psnr"], p284["psnr"]], "flip": [pi["flip"], p284["flip"]]}
    F.save_json({"results": results, "claim": claims}, f"{out}/numbers.json")
    F.log(f"[fig_slides] {claims}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
