"""``preint`` command line: render a scene, compare two images.

    preint render SCENE.xml -o OUT.exr|OUT.png [--spp N] [-D name=value ...] [--variant V]
    preint compare TEST REFERENCE [--json OUT.json] [--heatmap OUT.png]

A package of its own because ``import preint`` needs a Mitsuba variant already
set, and the CLI is what sets it (``--variant``).
"""
import argparse
import os
import sys
import tempfile

import numpy as np

MARK = "PreintError: "  # how Mitsuba's XML-loader wrapper shows our exception


class UsageError(ValueError):
    """A bad command line, found before any plugin is loaded."""


def plugin_message(exc):
    """The plugin's own sentence from inside Mitsuba's XML-loader wrapper, if there is one."""
    text = str(exc)
    i = text.rfind(MARK)
    if i < 0:
        return None
    return text[i + len(MARK):].splitlines()[0].strip()


def error_message(exc):
    """Our own sentence: from the exception, its causes (mi.render chains them) or
    the text of Mitsuba's XML-loader wrapper; else the first line of the outermost."""
    e = exc
    while e is not None:
        if isinstance(e, UsageError) or type(e).__name__ == "PreintError":
            return str(e)
        if plugin_message(e):
            return plugin_message(e)
        e = e.__cause__ or e.__context__
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def write_image(img, path):
    """Write EXR (linear) or PNG (sRGB, 8 bit) via a temporary file, then rename."""
    import mitsuba as mi
    ext = os.path.splitext(path)[1].lower()
    bmp = mi.Bitmap(img)
    if ext == ".png":
        bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=True)
    write_atomic(path, bmp.write)


def parse_defines(items):
    params = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise UsageError(f"-D: expected name=value, got '{item}'")
        params[name] = value
    return params


def load_variant(variant):
    """Set the variant, then import and register the plugins for it."""
    import mitsuba as mi
    if variant not in mi.variants():
        raise UsageError(f"--variant: '{variant}' is not available (have: {', '.join(mi.variants())})")
    mi.set_variant(variant)
    import preint
    preint.register()
    return mi


def cmd_render(args):
    # Every check that needs no rendering comes first: a failed run writes nothing.
    if not os.path.isfile(args.scene):
        raise UsageError(f"scene: file not found: {args.scene}")
    if os.path.splitext(args.output)[1].lower() not in (".exr", ".png"):
        raise UsageError(f"-o: output must end in .exr or .png, got '{args.output}'")
    out_dir = os.path.dirname(os.path.abspath(args.output))
    if not os.path.isdir(out_dir):
        raise UsageError(f"-o: folder does not exist: {out_dir}")
    if args.spp is not None and args.spp < 1:
        raise UsageError(f"--spp: must be >= 1, got {args.spp}")
    params = parse_defines(args.define)
    mi = load_variant(args.variant)
    scene = mi.load_file(args.scene, **params)
    img = mi.render(scene, spp=args.spp or 0)
    write_image(img, args.output)
    print(f"preint: wrote {args.output}")


def write_atomic(path, write):
    """Call write(tmp) on a temporary file beside ``path``, then rename it into place."""
    ext = os.path.splitext(path)[1]
    fd, tmp = tempfile.mkstemp(prefix=".preint-", suffix=ext, dir=os.path.dirname(os.path.abspath(path)))
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp made it private
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def cmd_compare(args):
    import json
    for opt, path, ext in (("--json", args.json, (".json",)), ("--heatmap", args.heatmap, (".png",))):
        if path and os.path.splitext(path)[1].lower() not in ext:
            raise UsageError(f"{opt}: must end in {ext[0]}, got '{path}'")
        if path and not os.path.isdir(os.path.dirname(os.path.abspath(path))):
            raise UsageError(f"{opt}: folder does not exist: {os.path.dirname(os.path.abspath(path))}")
    mi = load_variant(args.variant)
    from preint import metrics
    test = metrics.read_image(args.test, "test image")
    ref = metrics.read_image(args.reference, "reference image")
    result = metrics.compare(test, ref, with_flip=False)
    result["flip"], flip_map = metrics.flip(test, ref)
    rows = [("RMSE", f"{result['rmse']:.6g}"), ("relative RMSE", f"{result['rel_rmse']:.6g}"),
            ("PSNR [dB]", f"{result['psnr']:.2f}"), ("FLIP (LDR, mean)", f"{result['flip']:.6g}")]
    print(f"{'metric':<18} value")
    for name, value in rows:
        print(f"{name:<18} {value}")
    if args.json:
        doc = dict(result, test=os.path.abspath(args.test), reference=os.path.abspath(args.reference))
        write_atomic(args.json, lambda tmp: open(tmp, "w").write(json.dumps(doc, indent=2) + "\n"))
    if args.heatmap:
        heat = mi.Bitmap(np.ascontiguousarray(flip_map, dtype=np.float32))
        write_atomic(args.heatmap, lambda tmp: heat.convert(
            mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8, srgb_gamma=False).write(tmp))


def main(argv=None):
    ap = argparse.ArgumentParser(prog="preint", description="Pre-integrated volume rendering with Mitsuba 3")
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render a Mitsuba scene to EXR (linear) or PNG (sRGB)")
    r.add_argument("scene")
    r.add_argument("-o", "--output", required=True)
    r.add_argument("--spp", type=int, default=None, help="samples per pixel (default: the scene's)")
    r.add_argument("-D", dest="define", action="append", metavar="name=value",
                   help="fill an XML $name default (repeatable)")
    r.add_argument("--variant", default="llvm_ad_rgb")
    r.set_defaults(func=cmd_render)
    c = sub.add_parser("compare", help="error metrics of TEST against REFERENCE (EXR or PNG)")
    c.add_argument("test")
    c.add_argument("reference")
    c.add_argument("--json", help="also write the numbers as JSON")
    c.add_argument("--heatmap", help="write the FLIP error map as PNG")
    c.add_argument("--variant", default="llvm_ad_rgb")
    c.set_defaults(func=cmd_compare)
    args = ap.parse_args(argv)
    try:
        args.func(args)
    except Exception as e:  # Mitsuba wraps plugin errors raised during XML loading
        print(f"preint: error: {error_message(e)}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
