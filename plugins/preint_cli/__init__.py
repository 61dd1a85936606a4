"""``preint`` command line: render a scene or a volume, compare two images.

    preint render SCENE.xml -o OUT.exr|OUT.png [--spp N] [-D name=value ...] [--variant V]
    preint render VOLUME -o OUT.png [--preset NAME | --tf FILE.json] [--range LO HI] [--size WxH]
                  [--azimuth DEG] [--elevation DEG] [--zoom F] [--ortho] [--background R,G,B]
                  [--classification M] [--step S] [--spp N] [--shading phong] [--light AZ,EL]
                  [--save-scene S.xml]
    preint compare TEST REFERENCE [--json OUT.json] [--heatmap OUT.png]
    preint animate SCENE.xml (--turntable N | --camera-path PATH.json) -o frames/frame_%04d.png
                   [--video OUT.mp4] [--fps F] [--spp N] [-D name=value ...]
                   [--workers K | --scheduler ADDRESS]
    preint example NAME -o OUT.npy
    preint presets

A package of its own because ``import preint`` needs a Mitsuba variant already
set, and the CLI is what sets it (``--variant``).
"""
from .errors import UsageError, error_message  # noqa: F401  (the package's interface)
from .program import main, run_interruptible  # noqa: F401
from .output import unwritable, write_atomic, write_image  # noqa: F401
from .animate import camera_path  # noqa: F401
from .cluster import parse_size  # noqa: F401
