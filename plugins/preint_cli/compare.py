"""``preint compare``: error metrics of one image against a reference."""
import os

import numpy as np

from .errors import UsageError
from .output import check_output, write_atomic
from .scenes import load_variant


def run(args):
    """Print RMSE, relative RMSE, PSNR and FLIP of TEST against REFERENCE."""
    import json
    for opt, path, ext in (("--json", args.json, (".json",)), ("--heatmap", args.heatmap, (".png",))):
        if path:
            check_output(opt, path, ext)
    mi = load_variant(args.variant)
    from preint import metrics
    test = metrics.read_image(args.test, "test image")
    ref = metrics.read_image(args.reference, "reference image")
    if test.shape != ref.shape:
        raise UsageError(f"compare: image sizes differ: {test.shape[1]}x{test.shape[0]} "
                         f"vs {ref.shape[1]}x{ref.shape[0]}")
    bad = {}
    for name, img, path in (("test", test, args.test), ("reference", ref, args.reference)):
        nonfinite = ~np.all(np.isfinite(img), axis=-1)
        if nonfinite.any():
            y, x = np.argwhere(nonfinite)[0]
            bad[name] = {"non_finite_pixels": int(nonfinite.sum()), "first": [int(x), int(y)], "file": path}
    if bad:
        # no metric means anything over NaN pixels: report them, valid JSON, exit 2
        msg = "; ".join(f"{k} image {v['file']} has {v['non_finite_pixels']} non-finite pixel(s), "
                        f"the first at x={v['first'][0]}, y={v['first'][1]}" for k, v in bad.items())
        if args.json:
            doc = {"error": "non-finite pixels", "non_finite": bad,
                   "test": os.path.abspath(args.test), "reference": os.path.abspath(args.reference)}
            write_atomic(args.json, lambda tmp: open(tmp, "w").write(json.dumps(doc, indent=2, allow_nan=False) + "\n"))
        raise UsageError(f"compare: {msg}")
    if not np.any(ref):    # relative RMSE and PSNR are relative to the reference's signal
        raise UsageError(f"compare: the reference image {args.reference} is zero everywhere: relative RMSE and "
                         f"PSNR have no scale (compare against a reference with signal)")
    result = metrics.compare(test, ref, with_flip=False)
    result["flip"], flip_map = metrics.flip(test, ref, heatmap=bool(args.heatmap))
    result = {k: (v if np.isfinite(v) else None) if isinstance(v, float) else v for k, v in result.items()}
    fmt = lambda v, f: "inf" if v is None else format(v, f)    # PSNR of identical images
    rows = [("RMSE", fmt(result['rmse'], ".6g")), ("relative RMSE", fmt(result['rel_rmse'], ".6g")),
            ("PSNR [dB]", fmt(result['psnr'], ".2f")), ("FLIP (LDR, mean)", fmt(result['flip'], ".6g"))]
    print(f"{'metric':<18} value")
    for name, value in rows:
        print(f"{name:<18} {value}")
    if args.json:
        doc = dict(result, test=os.path.abspath(args.test), reference=os.path.abspath(args.reference))
        write_atomic(args.json, lambda tmp: open(tmp, "w").write(json.dumps(doc, indent=2, allow_nan=False) + "\n"))
    if args.heatmap:
        heat = mi.Bitmap(np.ascontiguousarray(flip_map, dtype=np.float32))
        write_atomic(args.heatmap, lambda tmp: heat.convert(
            mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=False).write(tmp))


def add_parser(sub):
    c = sub.add_parser("compare", help="error metrics of TEST against REFERENCE (EXR or PNG)")
    c.add_argument("test")
    c.add_argument("reference")
    c.add_argument("--json", help="also write the numbers as JSON")
    c.add_argument("--heatmap", help="write the FLIP error map as PNG")
    c.add_argument("--variant", default="llvm_ad_rgb")
    return c
