"""A TF sweep through scene parameters: one loaded scene, a peak moved through the CT head.

    python scripts/tf_sweep.py [--frames 24] [--res 256] [--mode preint]

Loads scenes/headsq.xml once, then for every frame moves one extinction peak (a
skin-coloured band plus a fixed bone ramp) through the head's scalar range by writing
``tf_points`` / ``tf_color`` / ``tf_extinction`` through ``mi.traverse`` and
``params.update()``, and renders.  Frames go to results/tf_sweep/frame_NN.png, with a
contact sheet (contact_sheet.png) and timings (timings.json).  Needs ../shared/data.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED = os.path.join(os.path.dirname(ROOT), "shared", "data")
OUT = os.path.join(ROOT, "results", "tf_sweep")


def sweep_tf(centre, width=0.03):
    """A peak of extinction 40 at ``centre`` (skin to bone colours along the range) and a
    bone ramp above s = 0.55 (the head's 12-bit values, normalised)."""
    lo, hi = max(centre - width, 1e-4), min(centre + width, 0.5)
    colour = np.array([1.0, 0.55, 0.35]) * (1 - centre) + np.array([0.95, 0.9, 0.8]) * centre
    points = [0.0, lo, centre, hi, 0.55, 0.7, 1.0]
    color = [[0, 0, 0], colour, colour, colour, [1, 0.95, 0.85], [1, 1, 0.95], [1, 1, 1]]
    extinction = [0, 0, 40, 0, 0, 25, 30]
    return np.array(points), np.array(color), np.array(extinction, dtype=np.float64)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--mode", default="preint")
    args = ap.parse_args(argv)
    if not 1 <= args.frames <= 1000:
        print("tf_sweep: --frames must lie in [1, 1000]", file=sys.stderr)
        return 2
    volume = os.path.join(SHARED, "headsq.nrrd")
    if not os.path.isfile(volume):
        print(f"tf_sweep: needs {volume} (../shared/data beside the checkout)", file=sys.stderr)
        return 2
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    import preint  # noqa: F401  (registers the plugins)
    from tqdm import tqdm

    scene = mi.load_file(os.path.join(ROOT, "scenes", "headsq.xml"), volume=volume,
                         res=str(args.res), classification=args.mode)
    params = mi.traverse(scene)
    key = next(k for k in params.keys() if k.endswith("tf_extinction"))[:-len("tf_extinction")]
    os.makedirs(OUT, exist_ok=True)
    centres = np.linspace(0.08, 0.45, args.frames)
    frames, times = [], []
    for i, c in enumerate(tqdm(centres, desc="tf_sweep", unit="frame")):
        points, color, extinction = sweep_tf(float(c))
        t = time.perf_counter()
        params[key + "tf_points"] = mi.TensorXf(points.astype(np.float32))
        params[key + "tf_color"] = mi.TensorXf(color.astype(np.float32))
        params[key + "tf_extinction"] = mi.TensorXf(extinction.astype(np.float32))
        params.update()
        img = mi.render(scene)
        bmp = mi.Bitmap(img).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
        times.append(time.perf_counter() - t)
        path = os.path.join(OUT, f"frame_{i:02d}.png")
        bmp.write(path)
        frames.append(np.array(bmp))
    cols = 6
    rows = -(-len(frames) // cols)
    h, w = frames[0].shape[:2]
    sheet = np.zeros((rows * h, cols * w, 3), np.uint8)
    for i, f in enumerate(frames):
        r, c = divmod(i, cols)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = f[..., :3]
    mi.Bitmap(sheet).write(os.path.join(OUT, "contact_sheet.png"))
    with open(os.path.join(OUT, "timings.json"), "w") as f:
        json.dump({"frames": len(frames), "res": args.res, "mode": args.mode,
                   "seconds_per_frame_median": float(np.median(times)),
                   "first_frame_seconds": times[0], "peak_centres": centres.tolist()}, f, indent=1)
    print(f"tf_sweep: {len(frames)} frames in {OUT}, median {np.median(times) * 1e3:.0f} ms a frame "
          f"(TF change + params.update() + render)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
