"""A diffuse sphere behind the CT head, lit by a point light through it over a black environment: preint against
Mitsuba's volpath (max_depth 2, emission off: the same image), and preint with emission.

    python scripts/fig_surfaces.py

Writes results/fig_surfaces/figure.png and numbers.json (mean green of the sphere, chi^2
per pixel of preint against volpath's noise).  Needs ../shared/data.
"""
import os
import sys

import numpy as np

import figlib as F

RES, SPP = 96, 256


def scene(emission):
    mi = F.mi
    T = mi.ScalarTransform4f
    box = [1.0, 1.0, 0.68115]
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "preint", "emission": emission, "step_size": 0.5},
        "sensor": {"type": "perspective", "fov": 40,
                   "to_world": T().look_at(origin=[0.5, -1.6, 0.4], target=[0.5, 0.9, 0.34], up=[0, 0, -1]),
                   "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
                   "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
        "lamp": {"type": "point", "position": [1.5, -1.2, -0.6], "intensity": {"type": "rgb", "value": [4, 4, 4]}},
        "volume": {"type": "tfmedium", "filename": os.path.join(F.SHARED, "headsq.nrrd"), "bits": 12,
                   "transfer_function": os.path.join(F.ROOT, "scenes", "tf", "ct_skin_bone.json")},
        "cube": {"type": "cube", "to_world": T().scale(box) @ T().translate([0.5] * 3) @ T().scale(0.5),
                 "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "volume"}},
        "ball": {"type": "sphere", "center": [0.5, 1.9, 0.34], "radius": 0.6,
                 "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.7, 0.7]}}}})


def main():
    F.require(os.path.join(F.SHARED, "headsq.nrrd"))
    mi = F.mi
    out = F.out_dir("surfaces")
    sc = scene(False)
    pre, vp, se, lit, chi2, mean_z = F.against_volpath(sc, SPP, seed=1, lit_min=0.03)
    with_emission = np.array(mi.render(scene(True)))[..., :3]
    numbers = {"pixels": f"{RES}x{RES}", "volpath_spp": SPP, "lit_pixels": int(lit.sum()),
               "mean_green_lit_preint": float(pre[lit][:, 1].mean()), "mean_green_lit_volpath": float(vp[lit][:, 1].mean()),
               "chi2_per_pixel": chi2, "mean_z": mean_z}
    fig, ax = F.plt.subplots(1, 4, figsize=(16, 4.2))
    F.show(ax[0], pre, "preint, emission off (a sphere behind the head)")
    F.show(ax[1], vp, f"volpath max_depth 2, {SPP} spp")
    F.error_map(fig, ax[2], pre, vp, se, lit, f"|preint - volpath| / std. error where lit (chi^2 {chi2:.2f})")
    F.show(ax[3], with_emission, "preint, emission on")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "figure.png"), dpi=110)
    F.save_json(numbers, os.path.join(out, "numbers.json"))
    F.log(f"[fig_surfaces] {numbers}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
