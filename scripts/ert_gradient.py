"""Gradients with early ray termination: the extinction_scale gradient against central
finite differences of the rendered image, with ERT on and off, on a nearly opaque volume.

    python scripts/ert_gradient.py

The derivative pass holds the stopping segment where the primal stopped, so with ERT on it
is the gradient of the truncated sum at a fixed length, not the derivative of the rendered
image (whose stopping point moves with the parameter).  The two differ where the image
depends on the parameter little more than the truncation does.  Writes
results/ert_gradient.json and prints the table (the README quotes it).
"""
import json
import os
import sys
import tempfile

import mitsuba as mi
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "tests"))
H = 0.01


def measure(helpers, folder, ert, tf_eval):
    kw = dict(ert_threshold=ert, segments="even")
    if tf_eval == "table":
        kw["table_size"] = 256
    sc = helpers.scene(os.path.join(folder, "thick.npy"), os.path.join(folder, "thick.json"),
                       helpers.preint_integrator("preint", **kw), sensor=helpers.perspective(res=16))
    ad, fd = helpers.extinction_scale_gradient(sc, H)
    return {"ert_threshold": ert, "tf_eval": tf_eval, "gradient": ad, "finite_difference": fd, "ratio": ad / fd}


def main():
    mi.set_variant("llvm_ad_rgb")
    import preint  # noqa: F401  (registers the plugins)
    import helpers
    rng = np.random.default_rng(3)
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        np.save(os.path.join(folder, "thick.npy"), (0.3 + 0.7 * rng.random((16, 16, 16))).astype(np.float32))
        helpers.write_tf(os.path.join(folder, "thick.json"), [0, 0.5, 1],
                         [[1, 0.2, 0.1], [0.2, 1, 0.3], [0.9, 0.9, 1]], [2, 40, 80])
        for ert in (1e-3, 0.0):
            for tf_eval in ("exact", "table"):
                rows.append(measure(helpers, folder, ert, tf_eval))
    print("| ert_threshold | tf_eval | gradient | finite difference | ratio |\n|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['ert_threshold']:g} | {r['tf_eval']} | {r['gradient']:.5g} | {r['finite_difference']:.5g} "
              f"| {r['ratio']:.4f} |")
    os.makedirs(os.path.join(ROOT, "results"), exist_ok=True)
    doc = {"volume": "16^3 uniform random s in [0.3, 1], TF extinction 2 / 40 / 80 at s = 0 / 0.5 / 1, unit cube",
           "camera": "perspective 16^2, 1 spp", "parameter": "extinction_scale at 1, central differences h = 0.01",
           "rows": rows}
    with open(os.path.join(ROOT, "results", "ert_gradient.json"), "w") as f:
        json.dump(doc, f, indent=2)
        f.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
