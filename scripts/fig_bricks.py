"""The figure of README's "Bricks": a volume as 2^3 bricks, each brick's part of the image,
C'_b (its premultiplied colour along every ray, the bricks in front's transmittance
included; rendered in this process one brick after another; a pixel's first sample), the
wave it is rendered in (its distance in bricks from the camera's), and the composite, which
equals the one-process image (the largest difference is printed in the title).

    python scripts/fig_bricks.py        # writes results/fig_bricks/bricks.png
"""
import json
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "results", "fig_bricks")


def main():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import preint  # noqa: F401
    from preint import distributed, synthetic
    os.makedirs(OUT, exist_ok=True)
    gen = os.path.join(ROOT, "scenes", "generated")
    os.makedirs(gen, exist_ok=True)
    vol = os.path.join(gen, "ml96_bricks.npy")
    np.save(vol, synthetic.marschner_lobb(96))
    tf = os.path.join(gen, "bricks_tf.json")
    json.dump({"points": [0, 0.3, 0.6, 1], "color": [[0, 0, 0], [1, 0.5, 0.2], [0.3, 0.6, 1], [1, 1, 1]],
               "extinction": [0, 0, 12, 30]}, open(tf, "w"))
    scene = os.path.join(gen, "bricks.xml")
    open(scene, "w").write(f"""<scene version="3.0.0"><integrator type="preint"/>
<sensor type="perspective"><float name="fov" value="38"/>
<transform name="to_world"><lookat origin="1.9, -1.3, 1.7" target="0.5, 0.5, 0.5" up="0, 0, 1"/></transform>
<film type="hdrfilm"><integer name="width" value="200"/><integer name="height" value="200"/><rfilter type="box"/></film>
</sensor><emitter type="constant"><rgb name="radiance" value="0.05"/></emitter>
<shape type="cube"><transform name="to_world"><scale value="0.5"/><translate value="0.5, 0.5, 0.5"/></transform>
<bsdf type="null"/><medium type="tfmedium" name="interior"><string name="filename" value="{vol}"/>
<string name="transfer_function" value="{tf}"/></medium></shape></scene>""")
    one = np.asarray(mi.render(mi.load_file(scene)))
    plan = distributed.Plan(("file", scene, {}), 2, mi.variant(), distributed.ranges_here)
    stats = {"parts": None}
    img = np.asarray(distributed.render(plan, distributed.run_here, stats=stats))
    diff = float(np.abs(img - one).max())
    parts = stats["parts"]
    waves = {plan.specs[b].index: w for b, w in stats["waves"].items()}
    order = sorted(parts, key=lambda i: (waves[i], i))
    fig, ax = plt.subplots(2, 5, figsize=(15, 6.9))
    tonemap = lambda x: np.clip(x, 0, 1) ** (1 / 2.2)
    for a, idx in zip(ax[:, :4].T.ravel(), order):
        a.imshow(tonemap(parts[idx].reshape(200, 200, -1)[..., :3]))
        a.set_title(f"brick {idx[0]},{idx[1]},{idx[2]} · wave {waves[idx]}", fontsize=10)
    ax[0, 4].imshow(tonemap(img[..., :3]))
    ax[0, 4].set_title("composite, front to back per sample", fontsize=10)
    ax[1, 4].imshow(np.abs(img - one)[..., :3].max(axis=2), cmap="magma", vmin=0, vmax=1e-5)
    ax[1, 4].set_title(f"|bricks - one process| (max {diff:.1e})", fontsize=10)
    for a in ax.ravel():
        a.set_xticks([]), a.set_yticks([])
    fig.suptitle("Marschner-Lobb 96^3 as 2^3 bricks: each brick's part of the image, C'_b (waves: distance in "
                 "bricks from the camera's)", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.96), h_pad=1.6)
    fig.savefig(os.path.join(OUT, "bricks.png"), dpi=80)
    print(f"wrote {os.path.join(OUT, 'bricks.png')} (max difference {diff:.2e})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
