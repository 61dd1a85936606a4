"""One big-volume measurement in a process of its own (scripts/bench.py case big_volumes).

    python scripts/bigvol.py N DTYPE FOLDER [CLASSIFICATION [VOXEL_STORAGE]]

Writes (once) a Marschner-Lobb volume of N^3 voxels as DTYPE (uint8 or uint16) .npy in
FOLDER, then loads it into a scene, renders a first and a warm 256^2 frame, and prints one
JSON line: load seconds (CLASSIFICATION, default preint; ``pre``'s first frame holds its
set-up, the pre-classified volume; ``write``: only write the volume; VOXEL_STORAGE, default auto: the medium's, float32 being
the layout before issue 27), first/warm frame seconds, peak RSS (GiB) after loading and at
the end.  DTYPE float32 writes the volume's values in [0, 1].
"""
import json
import os
import resource
import sys
import time

import numpy as np


def main():
    n, dtype, folder = int(sys.argv[1]), sys.argv[2], sys.argv[3]
    mode = sys.argv[4] if len(sys.argv) > 4 else "preint"
    storage = sys.argv[5] if len(sys.argv) > 5 else "auto"
    path = os.path.join(folder, f"ml{n}_{dtype}.npy")
    if not os.path.exists(path):
        x = (np.arange(n) + 0.5) / n * 2 - 1
        out = np.lib.format.open_memmap(path + ".part", mode="w+", dtype=dtype, shape=(n, n, n))
        top = np.iinfo(dtype).max if dtype != "float32" else 1.0
        X, Y = np.meshgrid(x, x, indexing="xy")
        r = np.sqrt(X ** 2 + Y ** 2)
        ring = 0.25 * (1 + np.cos(2 * np.pi * 6 * np.cos(np.pi * r / 2)))
        for z in range(n):               # Marschner-Lobb, slab by slab (f_M = 6, alpha = 0.25)
            v = (1 - np.sin(np.pi * x[z] / 2) + ring) / 2.5
            v = np.clip(v, 0, 1) * top
            out[z] = (v if dtype == "float32" else np.round(v)).astype(dtype)
        del out
        os.replace(path + ".part", path)
    if mode == "write":                  # the volume only (bricked runs read it)
        print(json.dumps({"n": n, "dtype": dtype, "file_gib": os.path.getsize(path) / 2 ** 30}))
        return 0
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import preint  # noqa: F401
    peak = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2 ** 20
    base = peak()
    tf = os.path.join(folder, "bigvol_tf.json")
    with open(tf, "w") as f:
        json.dump({"points": [0, 0.3, 0.6, 1], "color": [[0, 0, 0], [1, 0.5, 0.2], [0.3, 0.6, 1], [1, 1, 1]],
                   "extinction": [0, 0, 4, 8]}, f)
    T = mi.ScalarTransform4f
    t = time.perf_counter()
    sc = mi.load_dict({
        "type": "scene", "integrator": {"type": "preint", "classification": mode},
        "sensor": {"type": "perspective", "fov": 35,
                   "to_world": T().look_at(origin=[1.8, -1.2, 1.6], target=[0.5, 0.5, 0.5], up=[0, 0, 1]),
                   "film": {"type": "hdrfilm", "width": 256, "height": 256, "rfilter": {"type": "box"}}},
        "cube": {"type": "cube", "to_world": T().translate([0.5] * 3) @ T().scale(0.5), "bsdf": {"type": "null"},
                 "interior": {"type": "tfmedium", "filename": path, "transfer_function": tf,
                              "voxel_storage": storage}}})
    load = time.perf_counter() - t
    after_load = peak()
    t = time.perf_counter()
    np.asarray(mi.render(sc))
    first = time.perf_counter() - t
    t = time.perf_counter()
    np.asarray(mi.render(sc))
    warm = time.perf_counter() - t
    if len(sys.argv) > 6:                       # keep the image, for a comparison
        np.save(sys.argv[6], np.asarray(mi.render(sc)))
    print(json.dumps({"n": n, "dtype": dtype, "classification": mode, "voxel_storage": storage, "file_gib": os.path.getsize(path) / 2 ** 30, "load_s": load,
                      "first_frame_s": first, "warm_frame_s": warm, "peak_rss_after_load_gib": after_load,
                      "peak_rss_gib": peak(), "rss_before_load_gib": base}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
