"""`make demo`: generate the phantom and render scenes/phantom.xml into results/."""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def main():
    import mitsuba as mi
    mi.set_variant("llvm_ad_rgb")
    from preint import synthetic
    from preint_cli import main as cli
    synthetic.ensure_generated(os.path.join(ROOT, "scenes", "generated"))
    out = os.path.join(ROOT, "results", "demo")
    os.makedirs(out, exist_ok=True)
    scene = os.path.join(ROOT, "scenes", "phantom.xml")
    for ext in ("png", "exr"):
        rc = cli(["render", scene, "-o", os.path.join(out, f"phantom.{ext}"), "-D", "res=384"])
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(main())
