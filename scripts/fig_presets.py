"""Every preset of the package's library on the CT head: results/fig_presets/contact_sheet.png.

    python scripts/fig_presets.py

Each preset by name (tf_preset, no file), mapped onto the head's data range as ParaView
rescales a preset, with ParaView's default opacity (a ramp over the range) per 4 voxels of
distance, display colours made linear (tf_color_space srgb, the default), pre-integrated
at one sample per voxel, face view.  Needs ../shared/data.
"""
import os
import sys

import numpy as np

import figlib as F

INTEGRATOR = {"type": "preint", "classification": "preint"}


def main():
    F.require(os.path.join(F.SHARED, "headsq.nrrd"))
    from preint import paraview
    out = F.out_dir("presets")
    names = list(paraview.library())
    first, _ = F.axis_scene("headsq", None, INTEGRATOR, 8, "y", extra={"tf_preset": names[0]})
    unit = 4 * F.voxel_size(first)
    tiles = []
    for name in names:
        sc, _ = F.axis_scene("headsq", None, INTEGRATOR, 192, "y",
                             extra={"tf_preset": name, "opacity_unit_distance": unit})
        tiles.append((name, F.to_display(np.array(F.mi.render(sc)))))
        F.log(f"[fig_presets] {name}")
    cols = 4
    rows = -(-len(tiles) // cols)
    fig, axes = F.plt.subplots(rows, cols, figsize=(cols * 2.6, rows * 2.0))
    for ax in np.ravel(axes):
        ax.axis("off")
    for ax, (name, img) in zip(np.ravel(axes), tiles):
        ax.imshow(img)
        ax.set_title(name, fontsize=9)
    fig.suptitle("Library presets (tf_preset) on the CT head, pre-integrated, 1 sample per voxel", fontsize=10)
    fig.tight_layout()
    fig.savefig(os.path.join(out, "contact_sheet.png"), dpi=110)
    F.log(f"[fig_presets] wrote {out}/contact_sheet.png ({len(tiles)} presets)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
