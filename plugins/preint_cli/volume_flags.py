"""The volume flags of ``preint render`` and ``preint animate`` (argparse): what they mean is
``preint.volume_scene``'s, which checks them and makes the scene (after the variant is set)."""


def add_flags(p):
    """The volume flags of ``render`` and ``animate``."""
    g = p.add_argument_group("a volume file instead of a scene (.nrrd, .nhdr, .npy, .vol, .raw)")
    tf = g.add_mutually_exclusive_group()
    tf.add_argument("--preset", help="a library preset by name (`preint presets`; default 'Cool to Warm')")
    tf.add_argument("--tf", metavar="FILE.json", help="a TF file (points/color/extinction or a ParaView preset)")
    g.add_argument("--range", nargs=2, type=float, metavar=("LO", "HI"),
                   help="the preset's range in the data's raw values (default: the data's range)")
    g.add_argument("--rescale", nargs=2, type=float, metavar=("SLOPE", "INTERCEPT"),
                   help="data value = SLOPE raw + INTERCEPT, where a 3D Slicer preset's absolute values "
                        "(HU) are read (e.g. 1 -1024 for CT stored with an offset)")
    g.add_argument("--spacing", nargs=3, type=float, metavar=("X", "Y", "Z"),
                   help="voxel spacing (replaces the file's; default: the file's, else 1 1 1)")
    g.add_argument("--opacity-unit-distance", type=float, metavar="D",
                   help="a preset's opacities hold per D of world length, as ParaView's Scalar Opacity "
                        "Unit Distance (default: one voxel)")
    g.add_argument("--crop", nargs=6, type=float, metavar=("X0", "Y0", "Z0", "X1", "Y1", "Z1"),
                   help="keep this part of the volume's box (fractions along each axis)")
    g.add_argument("--clip", nargs=4, type=float, action="append", metavar=("A", "B", "C", "D"),
                   help="keep A x + B y + C z + D >= 0 (world space; up to 6 times)")
    g.add_argument("--size", default="512x512", metavar="WxH", help="image size (default 512x512)")
    g.add_argument("--view", default=None, choices=("anterior", "posterior", "left", "right", "superior", "inferior"),
                   help="start from 3D Slicer's view of the patient (the NRRD header's patient frame; else the axes "
                        "are LPS: x left, y posterior, z superior); --azimuth/--elevation turn from there")
    g.add_argument("--azimuth", type=float, default=0.0, metavar="DEG")
    g.add_argument("--elevation", type=float, default=0.0, metavar="DEG")
    g.add_argument("--zoom", type=float, default=1.0, metavar="F")
    g.add_argument("--pan", nargs=2, type=float, metavar=("DX", "DY"),
                   help="move the camera and its focal point along the view's right and up by these multiples "
                        "of the box's bounding radius")
    g.add_argument("--ortho", action="store_true", help="an orthographic camera")
    g.add_argument("--background", default=None, metavar="R,G,B",
                   help="linear RGB (default ParaView's background as it shows it, made linear)")
    g.add_argument("--classification", default=None,
                   help="post, pre, preint, preint_nosa, preint_1d (default preint; checked by the integrator)")
    g.add_argument("--blend", default=None,
                   help="composite (default), mip, minip, average: the maximum / minimum / mean of the scalar "
                        "along the ray, classified once")
    g.add_argument("--step", type=float, default=1.0, metavar="S", help="step in voxels (default 1)")
    g.add_argument("--shading", choices=("none", "phong"), default=None, help="default: none, or phong with --light")
    g.add_argument("--light", metavar="AZ,EL", help="a directional light at these angles from the view direction, "
                   "degrees, shading the volume (implies --shading phong; default: a headlight with phong)")
    g.add_argument("--bits", type=int, help="significant bits of integer data (e.g. 12)")
    g.add_argument("--dimensions", nargs=3, type=int, metavar=("X", "Y", "Z"), help="a raw file's voxels")
    g.add_argument("--dtype", help="a raw file's voxel type (uint8, uint16, float32, ...)")
    g.add_argument("--byte-order", choices=("little", "big"), help="a raw file's byte order")
    g.add_argument("--header-bytes", type=int, help="bytes before a raw file's voxels")
    g.add_argument("--save-scene", metavar="S.xml", help="also write the scene as Mitsuba XML")
    # (flag, attribute, default) of each: a scene file takes none of them
    p.set_defaults(volume_flags=[(a.option_strings[0], a.dest, a.default) for a in g._group_actions])
