"""One big-volume measurement in a process of its own (scripts/bench.py case big_volumes).

    python scripts/bigvol.py N DTYPE FOLDER [CLASSIFICATION]

Writes (once) a Marschner-Lobb volume of N^3 voxels as DTYPE (uint8 or uint16) .npy in
FOLDER, then loads it into a scene, renders a first and a warm 256^2 frame, and prints one
JSON line: load seconds (CLASSIFICATION, default preint; ``pre``'s first frame holds its
set-up, the pre-classified volume), first/warm frame seconds, peak RSS (GiB) after loading and at the end.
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
    path = os.path.join(folder, f"ml{n}_{dtype}.npy")
    if not os.path.exists(path):
        x = (np.arange(n) + 0.5) / n * 2 - 1
        out = np.lib.format.open_memmap(path + ".part", mode="w+", dtype=dtype, shape=(n, n, n))
        top = np.iinfo(dtype).max
        for z in range(n):               # Marschner-Lobb, slab by slab (f_M = 6, alpha = 0.25)
            X, Y = np.meshgrid(x, x, indexing="xy")
            r = np.sqrt(X ** 2 + Y ** 2)
            v = (1 - np.sin(np.pi * x[z] / 2) + 0.25 * (1 + np.cos(2 * np.pi * 6 * np.cos(np.pi * r / 2)))) / 2.5
            out[z] = np.round(np.clip(v, 0, 1) * top).astype(dtype)
        del out
        os.replace(path + ".part", path)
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
                 "interior": {"type": "tfmedium", "filename": path, "transfer_function": tf}}})
    load = time.perf_counter() - t
    after_load = peak()
    t = time.perf_counter()
    np.asarray(mi.render(sc))
    first = time.perf_counter() - t
    t = time.perf_counter()
    np.asarray(mi.render(sc))
    warm = time.perf_counter() - t
    print(json.dumps({"n": n, "dtype": dtype, "classification": mode, "file_gib": os.path.getsize(path) / 2 ** 30, "load_s": load,
                      "first_frame_s": first, "warm_frame_s": warm, "peak_rss_after_load_gib": after_load,
                      "peak_rss_gib": peak(), "rss_before_load_gib": base}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
