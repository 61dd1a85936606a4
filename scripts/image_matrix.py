"""Render a matrix of scenes x modes x segment kinds x skipping x features, for comparing
two commits bit for bit (issue 23: a refactor must not change a single image).

    python scripts/image_matrix.py render OUT.npz        # with this tree's package
    python scripts/image_matrix.py compare A.npz B.npz   # exit 1 on any difference

To render with another commit's package, put its ``plugins`` folder first on the path:
``git worktree add /tmp/old COMMIT && PYTHONPATH=/tmp/old/plugins python
scripts/image_matrix.py render old.npz``.  Only the public interface is used (scene dicts,
``mi.render``), plus the fetch counts where the integrator reports them.
"""
import argparse
import itertools
import os
import sys
import tempfile

import numpy as np

MODES = ("post", "pre", "preint", "preint_nosa", "preint_1d")
SEGMENTS = ("even", "cells", "cubic")
#: features: integrator properties and scene additions; cubic renders the unlit volume only
FEATURES = {
    "plain": ({}, {}),
    "jitter": ({"jitter": True}, {}),
    "lit": ({"shading": "phong"}, {"sun": True}),
    "iso": ({"iso_values": "0.3 0.6", "iso_opacity": 0.7}, {"sun": True}),
    "scatter_grid": ({"scattering": "single"}, {"sun": True, "albedo": True}),
    "scatter_rays": ({"scattering": "single", "shadows": "rays"}, {"sun": True, "albedo": True}),
    "surfaces": ({}, {"floor": True, "sun": True}),
}


def volume(directory):
    """A small volume with empty space (so that skipping skips) and structure."""
    from preint import synthetic
    v = synthetic.shepp_logan(24, bits=12).astype(np.float32) / 4095.0
    path = os.path.join(directory, "vol.npy")
    np.save(path, v)
    return path


def tf_file(directory, albedo):
    import json
    d = {"points": [0.0, 0.15, 0.25, 0.4, 0.55, 0.7, 1.0],
         "color": [[0, 0, 0], [1, 0.3, 0.1], [0.2, 0.5, 1], [1, 0.9, 0.3], [0.3, 1, 0.4], [1, 0.2, 0.8], [1, 1, 1]],
         "extinction": [0, 0, 6, 0, 14, 3, 9]}
    if albedo:
        d["albedo"] = [[0.2, 0.2, 0.2], [0.9, 0.8, 0.7], [0.5, 0.6, 0.9], [0.8, 0.8, 0.8], [0.6, 0.9, 0.6],
                       [0.9, 0.5, 0.8], [0.7, 0.7, 0.7]]
    path = os.path.join(directory, "tf_albedo.json" if albedo else "tf.json")
    with open(path, "w") as f:
        json.dump(d, f)
    return path


def sensors(mi):
    T = mi.ScalarTransform4f
    film = {"type": "hdrfilm", "width": 20, "height": 18, "rfilter": {"type": "box"}, "pixel_format": "rgba"}
    sampler = {"type": "stratified", "sample_count": 1, "jitter": False}
    return {
        "persp": {"type": "perspective", "fov": 40, "film": film, "sampler": sampler,
                  "to_world": T().look_at(origin=[1.7, -1.1, 1.9], target=[0.5, 0.5, 0.5], up=[0, 0, 1])},
        "ortho": {"type": "orthographic", "film": film, "sampler": sampler,
                  "to_world": T().look_at(origin=[0.5, 0.5, 3.0], target=[0.5, 0.5, 0.0], up=[0, 1, 0])
                  @ T().scale([0.6, 0.6, 1])},
    }


def scene_dict(mi, vol, tf, sensor, integrator, extras):
    T = mi.ScalarTransform4f
    cube = T().translate([0.5, 0.5, 0.5]) @ T().scale(0.5)
    d = {"type": "scene", "integrator": integrator, "sensor": sensor,
         "env": {"type": "constant", "radiance": {"type": "rgb", "value": [0.4, 0.45, 0.5]}},
         "cube": {"type": "cube", "to_world": cube, "bsdf": {"type": "null"},
                  "interior": {"type": "tfmedium", "filename": vol, "transfer_function": tf}}}
    if extras.get("sun"):
        d["sun"] = {"type": "directional", "direction": [-0.4, 0.7, -0.6],
                    "irradiance": {"type": "rgb", "value": [2.0, 1.9, 1.7]}}
    if extras.get("floor"):
        d["floor"] = {"type": "rectangle", "to_world": T().translate([0.5, 0.5, -0.05]) @ T().scale(1.5),
                      "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.5, 0.4]}}}
    return d


#: cases beyond the table matrix: (name, integrator properties, medium properties, extras);
#: the exact TF (no table_size), the defaults (nothing set), blends, clip planes, crop and
#: gradient opacity
EXTRA = [
    ("defaults", {}, {}, {}),
    ("defaults_lit", {"shading": "phong"}, {}, {"sun": True}),
    ("defaults_iso", {"iso_values": "0.45"}, {}, {"sun": True}),
    ("defaults_scatter", {"scattering": "single"}, {}, {"sun": True, "albedo": True}),
    ("defaults_surfaces", {}, {}, {"floor": True, "sun": True}),
    ("mip", {"blend": "mip"}, {}, {}),
    ("minip", {"blend": "minip"}, {}, {}),
    ("average", {"blend": "average"}, {}, {}),
    ("clip", {"clip_planes": "1 0.3 0 -0.45"}, {}, {}),
    ("clip_table", {"clip_planes": "0 0 1 -0.4 1 1 0 -0.6", "table_size": 256, "segments": "even"}, {}, {}),
    ("crop_go", {}, {"crop": "0.1 0 0.2 0.8 1 0.9", "gradient_opacity": "0 0.2 2 1"}, {}),
    ("crop_go_lit", {"shading": "phong", "table_size": 256, "segments": "cells"},
     {"crop": "0 0.2 0 1 0.7 1", "gradient_opacity": "0 0.5 3 1"}, {"sun": True}),
]


def cases():
    """(view, mode, segments, skipping, feature, tf_eval): the table matrix, then each mode
    and kind with the exact TF, unlit and lit."""
    for view, mode, seg, skip, feat in itertools.product(("persp", "ortho"), MODES, SEGMENTS, (False, True),
                                                         FEATURES):
        if seg == "cubic" and feat not in ("plain", "surfaces"):
            continue
        if seg != "even" and feat == "jitter":
            continue
        if view == "ortho" and feat not in ("plain", "lit"):
            continue
        yield view, mode, seg, skip, feat, "table"
    for view, mode, seg, skip, feat in itertools.product(("persp", "ortho"), MODES, SEGMENTS, (False, True),
                                                         ("plain", "lit")):
        if seg == "cubic" and feat != "plain":
            continue
        yield view, mode, seg, skip, feat, "exact"


def render_all(out):
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import preint  # noqa: F401  (registers the plugins)
    images, fetches = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        vol = volume(tmp)
        tfs = {False: tf_file(tmp, False), True: tf_file(tmp, True)}
        views = sensors(mi)
        runs = []
        for view, mode, seg, skip, feat, tf_eval in cases():
            props, extras = FEATURES[feat]
            integ = {"type": "preint", "classification": mode, "segments": seg, "empty_space_skipping": skip,
                     "step_size": 0.8, **props}
            if tf_eval == "table":
                integ["table_size"] = 128 if mode == "preint" else 512
            runs.append((f"{view}/{mode}/{seg}/skip={int(skip)}/{feat}" + ("/exact" if tf_eval == "exact" else ""),
                         views[view], integ, {}, extras))
        for view in views:
            for name, props, medium, extras in EXTRA:
                runs.append((f"{view}/{name}", views[view], {"type": "preint", **props}, medium, extras))
        for name, sensor, integ, medium, extras in runs:
            d = scene_dict(mi, vol, tfs[bool(extras.get("albedo"))], sensor, integ, extras)
            d["cube"]["interior"].update(medium)
            sc = mi.load_dict(d)
            integrator = sc.integrator()
            if hasattr(integrator, "render_measured"):      # this tree: the render returns its counts
                img, stats = integrator.render_measured(sc, seed=3, count_fetches=True)
                last = stats.fetches
            else:                                           # older commits: set a flag, read an attribute
                if hasattr(integrator, "count_fetches"):
                    integrator.count_fetches = True
                img = mi.render(sc, seed=3)
                last = getattr(integrator, "last_fetches", None)
            images[name] = np.array(img, dtype=np.float32)
            if last is not None:
                fetches[name] = np.array(last, dtype=np.uint32)
            print(name, float(images[name].mean()), flush=True)
    np.savez_compressed(out, **{"img:" + k: v for k, v in images.items()},
                        **{"fetch:" + k: v for k, v in fetches.items()})
    print(f"{len(images)} images -> {out}")


def compare(a, b):
    A, B = np.load(a), np.load(b)
    keys = sorted(set(A.files) | set(B.files))
    bad = 0
    for k in keys:
        if k not in A.files or k not in B.files:
            print(f"missing in {'B' if k in A.files else 'A'}: {k}")
            bad += 1
            continue
        x, y = A[k], B[k]
        if x.shape != y.shape or not np.array_equal(x.view(np.uint32), y.view(np.uint32)):
            diff = np.max(np.abs(x.astype(np.float64) - y.astype(np.float64))) if x.shape == y.shape else "shape"
            print(f"differs: {k} (max |diff| {diff})")
            bad += 1
    n_img = sum(k.startswith("img:") for k in keys)
    print(f"{len(keys) - bad} of {len(keys)} arrays bit for bit the same ({n_img} images)")
    return 1 if bad else 0


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render")
    r.add_argument("out")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    args = p.parse_args(argv)
    if args.cmd == "render":
        render_all(args.out)
        return 0
    return compare(args.a, args.b)


if __name__ == "__main__":
    sys.exit(main())
