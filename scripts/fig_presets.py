"""Contact sheets of the preset library on the CT head: results/fig_presets/.

    python scripts/fig_presets.py

* ``slicer_presets.png``: every 3D Slicer volume preset by name (tf_preset, no file) at its
  absolute values: the head's 12-bit values read as HU + 1024 (rescale "1 -1024": the
  usual offset of CT stored unsigned; the NRRD header names none), opacity per unit
  distance of one voxel, its own gradient opacity, shaded with its own coefficients by a
  headlight (shading phong: a preset never switches shading on by itself, the figure
  does, as Slicer shows them shaded), face view.
* ``colour_maps.png``: every ParaView colour map by name, mapped onto the head's data
  range as ParaView rescales a preset, with ParaView's default opacity (a ramp over the
  range) per 4 voxels of distance, unlit.
* ``contact_sheet.png``: for the README, the Slicer presets and, in the last row, nine of
  the colour maps.

Pre-integrated (the defaults: exact TF, cubic pieces, one voxel).  Needs ../shared/data.
"""
import os
import sys

import numpy as np

import figlib as F

RES = 128


def tiles(names, extra_of, integrator, emitters=None):
    out = []
    for name in names:
        sc, _ = F.axis_scene("headsq", None, integrator, RES, "y", extra=extra_of(name), emitters=emitters)
        out.append((name, F.to_display(np.array(F.mi.render(sc)))))
        F.log(f"[fig_presets] {name}")
    return out


def sheet(tiles_, cols, title, path, size=2.1, fontsize=7):
    rows = -(-len(tiles_) // cols)
    fig, axes = F.plt.subplots(rows, cols, figsize=(cols * size, rows * size * 0.85 + 0.4))
    for ax in np.ravel(axes):
        ax.axis("off")
    for ax, (name, img) in zip(np.ravel(axes), tiles_):
        ax.imshow(img)
        ax.set_title(name, fontsize=fontsize)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    F.plt.close(fig)


def main():
    F.require(os.path.join(F.SHARED, "headsq.nrrd"))
    from preint import paraview
    out = F.out_dir("presets")
    lib = paraview.library()
    slicer = [n for n, p in lib.items() if p.get("Kind") == "volume preset"]
    maps = [n for n, p in lib.items() if p.get("Kind") != "volume preset"]
    first, _ = F.axis_scene("headsq", None, {"type": "preint"}, 8, "y", extra={"tf_preset": maps[0]})
    unit = F.voxel_size(first)
    headlight = {"sun": {"type": "directional", "direction": [0.0, 1.0, 0.0],
                         "irradiance": {"type": "rgb", "value": [2.5] * 3}}}
    vols = tiles(slicer, lambda n: {"tf_preset": n, "rescale": "1 -1024", "opacity_unit_distance": unit},
                 {"type": "preint", "shading": "phong"}, headlight)
    cmaps = tiles(maps, lambda n: {"tf_preset": n, "opacity_unit_distance": 4 * unit}, {"type": "preint"})
    sheet(vols, 8, "3D Slicer volume presets (tf_preset) on the CT head at their HU values (HU = raw - 1024), "
                   "shaded by a headlight with each preset's coefficients", os.path.join(out, "slicer_presets.png"))
    sheet(cmaps, 14, "ParaView colour maps (tf_preset) on the CT head over its data range, ParaView's default "
                     "opacity ramp", os.path.join(out, "colour_maps.png"), size=1.3, fontsize=4)
    # the README's: the Slicer presets and a sample of the colour maps, one sheet
    pick = [t for t in cmaps if t[0] in ("Cool to Warm", "Black-Body Radiation", "Rainbow Uniform", "Turbo",
                                          "Inferno", "Viridis", "Jet", "X Ray", "Grayscale")]
    sheet(vols + pick, 8, "Library presets on the CT head: the 31 Slicer volume presets (shaded, HU) and "
                          "ParaView colour maps (last row)", os.path.join(out, "contact_sheet.png"))
    F.log(f"[fig_presets] wrote {out}: {len(vols)} volume presets, {len(cmaps)} colour maps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
