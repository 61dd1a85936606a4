"""Gradient shading on the CT head, and how fast each mode converges with it.

    python scripts/fig_lighting.py

Renders scenes/headsq_lit.xml (a directional light, shading="phong") unlit and lit with
preint at one voxel, and with an isosurface at s = 0.3 (bone) in the unlit skin, and measures on a Marschner-Lobb volume (a directional and a point
light) the relative RMSE of shaded post and preint against the shaded fine-step reference
(numpy, references.phong) over steps 2 .. 0.25.  Writes results/fig_lighting/figure.png and
numbers.json.  The head needs ../shared/data.
"""
import os
import sys

import numpy as np

import figlib as F

LIGHTS = [{"type": "directional", "direction": [0.4, 0.7, -0.6], "irradiance": [1.2, 1.1, 0.9]},
          {"type": "point", "position": [1.4, -0.6, 1.5], "intensity": [2.0, 2.2, 2.5]}]
COEFFS = (0.1, 0.7, 0.2, 10.0)
STEPS = (2.0, 1.0, 0.5, 0.25)


def ml_scene(vol, tf, mode, step, shading):
    mi = F.mi
    T = mi.ScalarTransform4f
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": "preint", "classification": mode, "step_size": step, "ert_threshold": 0.0,
                       "shading": shading},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[1.6, -1.2, 2.0], target=[0.5] * 3, up=[0, 0, 1]),
                   "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
                   "film": {"type": "hdrfilm", "width": 64, "height": 64, "rfilter": {"type": "box"}}},
        "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.3] * 3}},
        "sun": {"type": "directional", "direction": LIGHTS[0]["direction"],
                "irradiance": {"type": "rgb", "value": LIGHTS[0]["irradiance"]}},
        "lamp": {"type": "point", "position": LIGHTS[1]["position"],
                 "intensity": {"type": "rgb", "value": LIGHTS[1]["intensity"]}},
        "cube": {"type": "cube", "to_world": T().translate([0.5] * 3) @ T().scale(0.5), "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "filename": vol, "transfer_function": tf}}})


def main():
    from preint import metrics, references, synthetic
    head = os.path.join(F.SHARED, "headsq.nrrd")
    F.require(head)                                   # three of the four panels are the CT head
    out = F.out_dir("lighting")
    import tempfile
    tmp = tempfile.mkdtemp(prefix="preint-fig-lighting-")
    vol = os.path.join(tmp, "ml48.npy")
    np.save(vol, synthetic.marschner_lobb(48))
    tf = os.path.join(tmp, "smooth.json")
    from preint.tf import TransferFunction
    TransferFunction([0, 0.3, 0.45, 0.6, 0.8, 1.0], [[0, 0, 0], [0.9, 0.3, 0.1], [1, 0.8, 0.2], [0.2, 0.6, 1],
                                                     [1, 1, 1], [1, 1, 1]], [0, 4, 16, 6, 24, 24]).save(tf)
    ref = references.fine_step_image(ml_scene(vol, tf, "post", 1.0, "phong"), 1 / 32, shading=(COEFFS, LIGHTS)).image
    curves = {m: [float(metrics.rel_rmse(np.array(F.mi.render(ml_scene(vol, tf, m, st, "phong"))), ref))
                  for st in STEPS] for m in ("post", "preint", "preint_1d")}
    numbers = {"steps_voxels": STEPS, "rel_rmse_vs_shaded_reference": curves,
               "volume": "Marschner-Lobb 48^3, 64x64, a directional and a point light, VTK's coefficients"}
    fig, ax = F.plt.subplots(1, 4, figsize=(17, 4.2))
    scene = os.path.join(F.ROOT, "scenes", "headsq_lit.xml")
    iso = os.path.join(tmp, "headsq_iso.xml")
    with open(scene) as f, open(iso, "w") as g:
        g.write(f.read().replace('<integrator type="preint">',
                                 '<integrator type="preint"><string name="iso_values" value="0.3"/>'))
    tf_path = os.path.join(F.ROOT, "scenes", "tf", "ct_skin_bone.json")
    for a, (path, shading, title) in zip(ax[:3], ((scene, "none", "shading=none"), (scene, "phong", "shading=phong"),
                                                 (iso, "none", "iso_values=0.3 in the unlit skin"))):
        sc = F.mi.load_file(path, volume=head, res="384", shading=shading, tf=tf_path)
        F.show(a, np.array(F.mi.render(sc)), f"CT head, preint, 1 voxel, {title}")
    for m, e in curves.items():
        ax[3].loglog(STEPS, e, "o-", label=m)
    ax[3].invert_xaxis()
    ax[3].set_xlabel("step [voxels]"), ax[3].set_ylabel("rel. RMSE vs shaded fine-step reference")
    ax[3].set_title("shaded: per-sample (post) vs interpolated pre-integrated", fontsize=9)
    ax[3].legend()
    fig.tight_layout()
    fig.savefig(os.path.join(out, "figure.png"), dpi=110)
    F.save_json(numbers, os.path.join(out, "numbers.json"))
    F.log(f"[fig_lighting] {curves}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
