"""``preint view VOLUME [flags] | SCENE.xml``: the interactive viewer in the browser (``preint.viewer``)."""
import errno
import os
import secrets
import socket
import sys

from . import volume_flags
from .errors import UsageError
from .scenes import check_scene, load_variant


def run(args):
    """Check everything, then serve the viewer until interrupted (Ctrl-C)."""
    load_variant(args.variant)
    check_scene(args)
    from preint import volume_scene
    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port: must lie in [0, 65535], got {args.port}")
    save_dir = os.path.abspath(args.save_dir)
    if not os.path.isdir(save_dir) or not os.access(save_dir, os.W_OK):
        raise UsageError(f"--save-dir: {save_dir} is not a writable folder")
    check_port(args.host, args.port)
    try:
        from preint.viewer.app import ViewerApp
    except ImportError as e:
        raise UsageError(f"preint view needs the viewer's packages ({e.name}): pip install 'mitsuba-preint[view]'")
    if volume_scene.is_volume(args.scene):
        from preint.viewer.session import Session
        session = Session(args)       # the volume loads here: its errors come before serving
    else:
        from preint.viewer.scene_file import FileSession
        session = FileSession(args.scene)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"preint view: warning: serving on {args.host}: anyone on the network with the URL can drive it",
              file=sys.stderr)
    app = ViewerApp(session, secrets.token_urlsafe(24), save_dir=save_dir, host=args.host, port=args.port)

    def ready(a):
        print(f"preint view: {a.url}", flush=True)
        if not args.no_browser:
            import webbrowser
            webbrowser.open(a.url)
    try:
        app.start(on_ready=ready)
    finally:
        session.close()


def check_port(host, port):
    """A port in use (or a host that cannot be bound) refused in one line before anything starts."""
    if port == 0:
        return
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            s.bind((host, port))
    except OSError as e:
        what = "is in use" if e.errno == errno.EADDRINUSE else f"cannot be bound ({e.strerror})"
        raise UsageError(f"--port: {port} on {host} {what}")


def add_parser(sub):
    v = sub.add_parser("view", help="view a volume interactively in the browser: orbit, TF editor, presets")
    v.add_argument("scene", help="a volume (.nrrd, .nhdr, .npy, .vol, .raw) or a Mitsuba scene file with one "
                                 "tfmedium (its camera, TF, crop and preint options become editable)")
    v.add_argument("--port", type=int, default=0, help="port (default 0: a free one, printed)")
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1, this machine only)")
    v.add_argument("--no-browser", action="store_true", help="print the URL only")
    v.add_argument("--save-dir", default=".", metavar="DIR", help="where Save PNG and Save scene write (default .)")
    v.add_argument("--variant", default="llvm_ad_rgb")
    v.set_defaults(spp=None, define=None)
    volume_flags.add_flags(v)
    return v
