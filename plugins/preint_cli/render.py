"""``preint render``: a scene file, or a volume with ParaView's camera, to EXR or PNG."""
from . import volume_flags
from .cluster import brick_plan, check_cluster, cluster_flags, dask_client, render_bricks
from .errors import UsageError
from .output import ProgressBar, check_output, write_image
from .scenes import check_scene, check_spp, describe_volume, load_scene, load_variant, parse_defines, save_scene


def run(args):
    """Render a scene file, or a volume with ParaView's camera, to EXR or PNG."""
    # Every check that needs no rendering comes first: a failed run writes nothing.  (The
    # variant first: the checks of files use the library's.)
    mi = load_variant(args.variant)
    check_scene(args)
    check_output("-o", args.output, (".exr", ".png"), "output")
    check_spp(args.spp)
    parse_defines(args.define)
    check_cluster(args)
    scene, source = load_scene(args, mi)
    if args.bricks is not None:
        with dask_client(args, args.worker_gib) as client:
            plan, run_bricks = brick_plan(args, source, client, scene)
            img = render_bricks(plan, run_bricks, args.spp, report=True)
    else:
        if args.workers or args.scheduler:
            raise UsageError("--workers / --scheduler: preint render spreads a frame over workers as --bricks N")
        bar = ProgressBar(scene.integrator())
        img = mi.render(scene, spp=args.spp or 0)
        bar.close()
        describe_volume(args, scene)       # (after the render: a run that fails says one line)
    write_image(img, args.output)
    save_scene(args, source)
    print(f"preint: wrote {args.output}" + (f" and {args.save_scene}" if args.save_scene and source[0] == "xml" else ""))


def add_parser(sub):
    r = sub.add_parser("render", help="render a Mitsuba scene, or a volume file with ParaView's camera, "
                                      "to EXR (linear) or PNG (sRGB)")
    r.add_argument("scene", help="SCENE.xml, or a volume (.nrrd, .nhdr, .npy, .vol, .raw)")
    r.add_argument("-o", "--output", required=True)
    r.add_argument("--spp", type=int, default=None, help="samples per pixel (default: the scene's)")
    r.add_argument("-D", dest="define", action="append", metavar="name=value",
                   help="fill an XML $name default (repeatable)")
    r.add_argument("--variant", default="llvm_ad_rgb")
    cluster_flags(r)
    volume_flags.add_flags(r)
    return r
