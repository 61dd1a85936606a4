"""The CT head lit from the side by single scattering with volumetric shadows: preint
against Mitsuba's volpath (max_depth 2, the same medium, emission off), with the error map.

    python scripts/fig_scattering.py

Writes results/fig_scattering/figure.png and numbers.json.  Needs ../shared/data.
"""
import os
import sys

import numpy as np

import figlib as F

RES, SPP = 128, 256


def scene(shadows="grid"):
    mi = F.mi
    T = mi.ScalarTransform4f
    sc = mi.load_dict({
        "type": "scene",
        "integrator": {"type": "preint", "emission": False, "scattering": "single", "shadows": shadows},
        "sensor": {"type": "perspective", "fov": 30,
                   "to_world": T().look_at(origin=[-1.3, -1.7, 0.1], target=[0.5, 0.5, 0.34], up=[0, 0, -1]),
                   "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
                   "film": {"type": "hdrfilm", "width": RES, "height": RES, "rfilter": {"type": "box"}}},
        "sun": {"type": "directional", "direction": [1.0, -0.3, -0.2], "irradiance": {"type": "rgb", "value": [3, 3, 3]}},
        "volume": {"type": "tfmedium", "filename": os.path.join(F.SHARED, "headsq.nrrd"), "bits": 12,
                   "transfer_function": os.path.join(F.ROOT, "scenes", "tf", "ct_skin_bone.json"),
                   "phase": {"type": "hg", "g": 0.3}},
        "cube": {"type": "cube", "to_world": T().scale([1.0, 1.0, 0.68115]) @ T().translate([0.5] * 3) @ T().scale(0.5),
                 "bsdf": {"type": "null"}, "interior": {"type": "ref", "id": "volume"}}})
    params = mi.traverse(sc)
    params["volume.tf_albedo"] = mi.TensorXf(np.full(np.array(params["volume.tf_albedo"]).shape, 0.8, np.float32))
    params.update()
    return sc


def main():
    F.require(os.path.join(F.SHARED, "headsq.nrrd"))
    out = F.out_dir("scattering")
    pre, vp, se, lit, chi2, mean_z = F.against_volpath(scene(), SPP, seed=2, lit_min=0.01)
    numbers = {"pixels": f"{RES}x{RES}", "volpath_spp": SPP, "lit_pixels": int(lit.sum()),
               "chi2_per_pixel": chi2, "mean_z": mean_z,
               "mean_preint": float(pre[lit].mean()), "mean_volpath": float(vp[lit].mean())}
    fig, ax = F.plt.subplots(1, 3, figsize=(13, 4.4))
    scale = 1.0 / max(np.percentile(vp[lit], 99), 1e-6)
    F.show(ax[0], pre, "preint, single scattering, shadow grid", scale)
    F.show(ax[1], vp, f"volpath max_depth 2, {SPP} spp", scale)
    F.error_map(fig, ax[2], pre, vp, se, lit, f"|preint - volpath| / std. error (chi^2 {chi2:.2f})")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "figure.png"), dpi=110)
    F.save_json(numbers, os.path.join(out, "numbers.json"))
    F.log(f"[fig_scattering] {numbers}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
