"""Shared pieces of the figure scripts: scenes viewed along an axis, references, errors.

A figure is never drawn without its inputs: ``require`` exits 2 with one line, naming the
file, before any work (matplotlib, the figures extra, is imported only when a figure is
drawn, and a missing one is one line too)."""
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: the real CT volumes (not in a clone); PREINT_SHARED_DATA points elsewhere
SHARED = os.environ.get("PREINT_SHARED_DATA") or os.path.join(os.path.dirname(ROOT), "shared", "data")
RESULTS = os.path.join(ROOT, "results")

import mitsuba as mi  # noqa: E402

mi.set_variant("llvm_ad_rgb")
import preint  # noqa: E402,F401  (registers the plugins)
from preint import metrics, references, synthetic  # noqa: E402
from preint.tf import TransferFunction  # noqa: E402



def __getattr__(name):
    """``figlib.plt``: matplotlib's pyplot, imported when a figure is first drawn."""
    if name != "plt":
        raise AttributeError(name)
    try:
        import matplotlib
    except ImportError:
        fail("needs matplotlib, the figures extra: pip install -e '.[figures]' (or: make figures)")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    globals()["plt"] = plt
    return plt


def fail(message):
    """One line on stderr, exit 2: nothing is written."""
    sys.stderr.write(f"{os.path.basename(sys.argv[0]) or 'figure'}: {message}\n")
    raise SystemExit(2)


def require(*paths):
    """Every input file there, or one line naming the first missing one and exit 2."""
    for path in paths:
        if not os.path.isfile(path):
            fail(f"needs {os.path.abspath(path)}, which this checkout does not have (the real CT volumes "
                 f"are in ../shared/data, or set PREINT_SHARED_DATA); nothing written")

T4 = mi.ScalarTransform4f
UNIT_CUBE = T4().translate([0.5, 0.5, 0.5]) @ T4().scale(0.5)
TF_DIR = os.path.join(ROOT, "scenes", "tf")
SMOOTH = dict(points=[0, 0.3, 0.45, 0.6, 0.8, 1.0],
              color=[[0, 0, 0], [0.9, 0.3, 0.1], [1, 0.8, 0.2], [0.2, 0.6, 1], [1, 1, 1], [1, 1, 1]],
              extinction=[0, 2, 8, 3, 12, 12])


def out_dir(name):
    d = os.path.join(RESULTS, f"fig_{name}")
    os.makedirs(d, exist_ok=True)
    return d


def log(msg):
    print(msg, flush=True)


def write_tf(path, points, color, extinction):
    return TransferFunction(points, color, extinction).save(path)


def volume(name):
    """Path of a volume: 'headsq' (real CT, read from ../shared/data) or generated ones."""
    if name == "headsq":
        require(os.path.join(SHARED, "headsq.nrrd"))
        return os.path.join(SHARED, "headsq.nrrd"), {"bits": 12}, (1.0, 1.0, 93 * 1.5 / (64 * 3.2))
    gen = os.path.join(ROOT, "scenes", "generated")
    os.makedirs(gen, exist_ok=True)
    n = {"ml64": 64, "ml41": 41}[name]
    path = os.path.join(gen, f"{name}.npy")
    if not os.path.isfile(path):
        np.save(path, synthetic.marschner_lobb(n))
    return path, {}, (1.0, 1.0, 1.0)


def axis_scene(vol_name, tf, integrator, res, view="y", bg=0.05, extra=None, emitters=None):
    """An orthographic view along one axis of the box: ray samples form planar slices.
    'y' looks at the face of the CT head (from -y), 'z' down the z axis.  ``extra``: more
    medium properties; ``emitters``: more scene entries (lights) by name."""
    path, medium, box = volume(vol_name)
    bx, by, bz = box
    if view == "y":
        cam = T4().look_at(origin=[bx / 2, -2.0, bz / 2], target=[bx / 2, by / 2, bz / 2], up=[0, 0, -1]) \
            @ T4().scale([bx / 2 * 1.02, bz / 2 * 1.02, 1])
        depth = by
    else:
        cam = T4().look_at(origin=[bx / 2, by / 2, 3.0], target=[bx / 2, by / 2, 0], up=[0, 1, 0]) \
            @ T4().scale([bx / 2 * 1.02, by / 2 * 1.02, 1])
        depth = bz
    w, h = (res, int(round(res * bz / bx))) if view == "y" else (res, res)
    sensor = {"type": "orthographic", "to_world": cam,
              "sampler": {"type": "stratified", "sample_count": 1, "jitter": False},
              "film": {"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}}}
    med = {"type": "tfmedium", "filename": path}
    if tf is not None:         # None: the medium names a library preset (extra tf_preset)
        med["transfer_function"] = tf
    med.update(medium)
    med.update(extra or {})
    sc = mi.load_dict({"type": "scene", "integrator": integrator, "sensor": sensor,
                       "env": {"type": "constant", "radiance": {"type": "rgb", "value": [bg] * 3}},
                       "cube": {"type": "cube", "to_world": T4().scale(list(box)) @ UNIT_CUBE,
                                "bsdf": {"type": "null"}, "interior": med}, **(emitters or {})})
    return sc, depth


def voxel_size(sc):
    return medium_of(sc).voxel_size


def medium_of(sc):
    from preint.scene import find_tfmedium
    return find_tfmedium(sc, "figure")


def step_for_slices(vol_name, tf, view, slices):
    """step_size (in voxel lengths) that puts ``slices`` samples across the depth."""
    sc, depth = axis_scene(vol_name, tf, {"type": "preint"}, 8, view)
    return depth / slices / voxel_size(sc)


def render(vol_name, tf, mode, step, res, view="y", **kw):
    integ = {"type": "preint", "classification": mode, "step_size": float(step), **kw}
    sc, _ = axis_scene(vol_name, tf, integ, res, view)
    t = time.perf_counter()
    img = np.array(mi.render(sc), dtype=np.float64)
    return img, time.perf_counter() - t


def reference(vol_name, tf, res, view="y"):
    sc, _ = axis_scene(vol_name, tf, {"type": "preint"}, res, view)
    return references.fine_step_image(sc)


def errors(img, ref):
    m = metrics.compare(img, ref)
    return m


def to_display(img):
    return np.clip(metrics.srgb(img), 0, 1)


def against_volpath(sc, spp, seed, lit_min):
    """preint and Mitsuba's volpath (max_depth 2: direct light and single scattering) through
    the scene's pixel centres: (preint, volpath, its standard error, the pixels lit above
    ``lit_min``, chi^2 per lit pixel, mean z)."""
    from preint import references
    pre = np.array(mi.render(sc))[..., :3]
    vp, se = references.mc_image(sc, mi.load_dict({"type": "volpath", "max_depth": 2}), spp, seed=seed)
    vp, se = vp[..., :3], se[..., :3]
    lit = vp.mean(-1) > lit_min
    z = (pre - vp)[lit] / np.maximum(se[lit], 1e-4)
    return pre, vp, se, lit, float(np.mean(z ** 2)), float(np.mean(z))


def show(ax, img, title, scale=1.0):
    """A linear image on an axis, gamma 2.2, clipped."""
    ax.imshow(np.clip(img[..., :3] * scale, 0, 1) ** (1 / 2.2))
    ax.set_title(title, fontsize=9)
    ax.axis("off")


def error_map(fig, ax, pre, ref, se, lit, title):
    """|pre - ref| in units of the reference's standard error, on the lit pixels."""
    zmap = np.where(lit, np.abs(pre - ref).mean(-1) / np.maximum(se.mean(-1), 1e-4), 0.0)
    im = ax.imshow(zmap, vmin=0, vmax=4, cmap="magma")
    ax.set_title(title, fontsize=9)
    ax.axis("off")
    fig.colorbar(im, ax=ax, fraction=0.046)


def save_json(obj, path):
    with open(path, "w") as f:
        json.dump(obj, f, indent=1)
