"""``preint example``: a volume the package makes in code, for a first render without data."""
import os

import numpy as np

from .errors import UsageError
from .output import check_output, write_atomic
from .scenes import load_variant


def run(args):
    """Write one of the package's generated volumes (no data needed: they are made in code)."""
    load_variant(args.variant)
    from preint import synthetic
    names = {os.path.splitext(k)[0]: k for k in synthetic.GENERATED}
    if args.name not in names:
        raise UsageError(f"example: unknown name '{args.name}' (one of {', '.join(names)})")
    check_output("-o", args.output, (".npy",), "the volume")
    volume = synthetic.GENERATED[names[args.name]]()
    write_atomic(args.output, lambda tmp: np.save(tmp, volume))
    print(f"preint: wrote {args.output} ({' x '.join(str(n) for n in volume.shape[::-1])} voxels, {volume.dtype})")


def add_parser(sub):
    e = sub.add_parser("example", help="write an example volume made in code (phantom, marschner_lobb)")
    e.add_argument("name")
    e.add_argument("-o", "--output", required=True, help="the volume, .npy")
    e.add_argument("--variant", default="llvm_ad_rgb")
    return e
