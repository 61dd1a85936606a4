"""``preint presets``: the presets shipped with the package."""
from .scenes import load_variant


def run(args):
    """The presets shipped with the package, usable as tf_preset without a file."""
    load_variant(args.variant)
    from preint import paraview
    lib = paraview.library()
    width = max(len(n) for n in lib)
    print(f"{'name':<{width}}  {'kind':<13} {'colour space':<12} {'nodes':>5}  source; licence")
    for name, p in lib.items():
        print(f"{name:<{width}}  {p.get('Kind', 'colour map'):<13} {p.get('ColorSpace', 'RGB'):<12} "
              f"{len(p['RGBPoints']) // 4:>5}  {p.get('Source', '')}; {p.get('License', '')}")
    kinds = [p.get("Kind", "colour map") for p in lib.values()]
    print(f"{len(lib)} presets: {kinds.count('colour map')} colour maps (mapped onto the data's range), "
          f"{kinds.count('volume preset')} volume presets (absolute values, opacity, shading)")


def add_parser(sub):
    p = sub.add_parser("presets", help="list the presets shipped with the package (tf_preset names): "
                                       "ParaView's colour maps, 3D Slicer's volume presets")
    p.add_argument("--variant", default="llvm_ad_rgb")
    return p
