"""What the viewer shows, without its page: the volume's options (``volume_scene``'s), the
camera, the edited TF, and the two kinds of frame.

- A **final** frame is the render of the scene XML that *Save scene* writes (loaded from that
  very text, the TF from its JSON file), so it is the same bits as ``preint render`` of the
  saved scene.  It is marched in lane ranges and a newer input cancels it between them.
- A **preview** frame renders the same scene, kept loaded, with the camera and TF set through
  ``mi.traverse``, on a coarser film with the table / even-step integrator, sized from the
  preview times measured so far.
"""
import copy
import hashlib
import json
import math
import os
import tempfile
import threading
import time

import mitsuba as mi
import numpy as np

from .. import frames, paraview, volume_scene
from ..blend import BLENDS as BLEND_KINDS, Integral
from ..classify import MODES
from ..errors import PreintError
from ..tf import TransferFunction
from .editor import EditorTF

#: The largest image Save PNG writes (pixels a side)
MAX_SAVE = 8192
#: Preview films: the longest side's bounds, and the time a preview aims at
PREVIEW_MIN, PREVIEW_START, PREVIEW_TARGET_S = 64, 256, 0.1
#: ... and the sides a preview film takes (each about twice the pixels of the one before):
#: a film of another size compiles new kernels (~150 ms here), so the sizes are few
PREVIEW_SIDES = (64, 96, 128, 192, 256, 384, 512, 768, 1024, 1536, 2048, 3072, 4096)
#: A final frame is marched in this many lane ranges: a newer input waits at most one
FINAL_CHUNKS = 8
#: What the page may choose among, from the integrator's registries (it checks the rest)
CLASSIFICATIONS = tuple(MODES)
BLENDS = tuple(BLEND_KINDS)


class Cancelled(Exception):
    """A final frame stopped because a newer input came."""


class Frame:
    """A rendered frame: linear RGB (h, w, 3) float32, its kind, size and cost."""

    def __init__(self, image, kind, seconds, generation):
        self.image, self.kind, self.seconds, self.generation = image, kind, seconds, generation

    @property
    def status(self):
        h, w = self.image.shape[:2]
        return f"{self.kind} {w}x{h} {self.seconds * 1e3:.0f} ms"


class Session:
    """The viewer's state and renders.  Every method that renders runs on one thread (the
    page's worker); the page changes state through ``update`` and ``set_tf`` from any
    thread, each change bumping ``generation`` (which cancels a final frame in flight)."""

    def __init__(self, opts):
        self._check(opts)
        self.opts = copy.copy(opts)
        self.opts.spp, self.opts.save_scene = None, None
        self.lock = threading.Lock()
        self.render_lock = threading.Lock()
        self.generation = 0
        self.tmp = tempfile.mkdtemp(prefix="preint-view-")
        self.preview_side = PREVIEW_START
        self.preview_times = []
        self._preview_films = set()               # the film sizes rendered (compiled) so far
        self._final_cache = (None, None)          # (XML text, scene)
        self._preview_integrator = (None, None)   # (its properties, the integrator)
        self.edited = False
        self._load_preview()
        self.tf = self._initial_tf()

    # -- the scene -----------------------------------------------------------------------
    def xml(self, for_saving=None, **options):
        """The scene XML of the current state (``options`` replacing some).  An edited TF goes
        in as a JSON file (the project's: points over s, linear colour, extinction):
        ``for_saving`` names it, else a file of the session's own."""
        o = copy.copy(self.opts)
        o.__dict__.update(options)
        if self.edited:
            path = for_saving or os.path.join(self.tmp, "tf-" + self.tf_key() + ".json")
            if not os.path.exists(path) or for_saving:
                self.renderer_tf().save(path)
            o.tf, o.preset, o.range, o.rescale, o.opacity_unit_distance = path, None, None, None, None
        return volume_scene.scene_xml(o, mi)

    def _preview_xml(self):
        """The scene XML previews load: the options', the TF unedited (set through mi.traverse)."""
        return volume_scene.scene_xml(self.opts, mi)

    def _load_preview(self):
        """The scene previews render, loaded again when what is not camera or TF changes."""
        scene = mi.load_string(self._preview_xml())
        # the film, step, cube and emitters checked before any frame (preint.check's, for the preint integrator)
        if hasattr(scene.integrator(), "check_render"):      # (a scene file's may be Mitsuba's own)
            scene.integrator().check_render(scene, scene.sensors()[0], 0)
        self.scene, self.params = scene, frames.FrameParams(scene)
        self.medium = next(s.interior_medium() for s in scene.shapes() if s.interior_medium() is not None)
        self.extent = [float(v) for v in self.medium.extent]
        self.placement = self.medium.tf_placement
        if self.edited:
            self._apply_tf()

    def _initial_tf(self):
        """The editor's TF of the medium as loaded: the preset's own nodes, or the file's points."""
        u = self.placement["unit_distance"]
        preset = self._initial_preset()
        if preset is not None and not preset.get("UseLogScale"):
            return EditorTF.from_preset(preset, self.placement)
        return EditorTF.from_tf(TransferFunction.from_tensors(self.params.scene[self.params.tf_prefix + "tf_points"],
                                                              self.params.scene[self.params.tf_prefix + "tf_color"],
                                                              self.params.scene[self.params.tf_prefix + "tf_extinction"]),
                                u)

    def _initial_preset(self):
        """The preset (its ParaView record) the medium was loaded with, or None (a TF of points)."""
        if not self.opts.tf:
            return paraview.library()[paraview.find_preset(self.opts.preset or volume_scene.DEFAULT_PRESET)[1]]
        with open(self.opts.tf) as f:
            d = json.load(f)
        return paraview.pick(d, self.opts.preset, self.opts.tf) if paraview.is_preset(d) else None

    def histogram(self, bins=128):
        """(x, count) pairs of the data's raw values: the editor's background."""
        t, k = self.medium.field.sampled_texels()        # (8/16-bit volumes publish no 'data': their texels)
        s = np.asarray(t, np.float64).ravel() * k
        lo, hi = self.raw_range()
        counts, edges = np.histogram(self.raw_of_s(s), bins=bins, range=(lo, hi))
        y = np.log1p(counts) / max(np.log1p(counts).max(), 1e-30)
        return [[float(x), float(c)] for x, c in zip(0.5 * (edges[1:] + edges[:-1]), y)]

    def raw_of_s(self, s):
        return self.placement["raw_of_s"](np.asarray(s, np.float64))

    def s_of_raw(self, v):
        lo, hi = self.raw_of_s(0.0), self.raw_of_s(1.0)
        return (np.asarray(v, np.float64) - lo) / (hi - lo)

    def raw_range(self):
        lo, hi = self.placement["s_range"]
        a, b = float(self.raw_of_s(lo)), float(self.raw_of_s(hi))
        return (a, b) if b > a else (a, a + 1.0)

    # -- changes from the page ---------------------------------------------------------
    #: the options that change the scene itself (its emitters, medium, TF), not only the
    #: integrator (which every frame builds from the options): a change reloads the scene (a
    #: preset always: it replaces an edited TF, even the preset's own)
    RELOAD = ("shading", "light", "crop", "preset")

    def update(self, **changes):
        """Set options (camera: azimuth, elevation, zoom, pan; and RELOAD's), each checked
        as ``preint render``'s flags are; a preset replaces the edited TF."""
        o = copy.copy(self.opts)
        for k, v in changes.items():
            if not hasattr(o, k):
                raise PreintError(f"{k}: not an option of the view")
            setattr(o, k, v)
        if "light" in changes and changes["light"] is not None:
            o.shading = "phong"
        if "preset" in changes:
            o.tf = None
        self._check(o)
        with self.lock:
            old, self.opts = self.opts, o
            self.generation += 1
            try:
                if "preset" in changes or any(getattr(old, k) != getattr(o, k) for k in self.RELOAD if k in changes):
                    if "preset" in changes:
                        self.edited = False
                    self._load_preview()
                    if "preset" in changes:
                        self.tf = self._initial_tf()
            except Exception:
                self.opts = old
                self._load_preview()
                raise

    def _check(self, o):
        """Options checked as ``preint render``'s flags are (one line naming the option)."""
        try:
            volume_scene.check_flags(o)
        except volume_scene.FlagError as e:
            raise PreintError(str(e))
        check_choices(o)

    def set_tf(self, tf):
        """The editor's new TF (an EditorTF), checked by building the renderer's."""
        tf.transfer_function()
        if self.edited and json.dumps(tf.preset()) == json.dumps(self.tf.preset()):
            return                 # the same TF again (an input's change event on blur): nothing to render
        with self.lock:
            self.tf, self.edited = tf, True
            self.generation += 1
            self._apply_tf()

    def renderer_tf(self):
        return self.tf.transfer_function()

    def tf_key(self):
        return hashlib.sha1(json.dumps(self.tf.preset(), sort_keys=True).encode()).hexdigest()[:16]

    def _apply_tf(self):
        tf = self.renderer_tf()
        self.params.apply({"tf": (tf.points, tf.color, tf.extinction, tf.albedo)})

    # -- frames ----------------------------------------------------------------------------
    def _sensor(self, w, h):
        """(sensor, camera to_world): the camera of the options as a sensor with a w x h film
        (ParaView's, as the XML)."""
        o = self.opts
        origin, target, up, scale = volume_scene.camera([0, 0, 0], self.extent, o.azimuth, o.elevation, o.zoom,
                                                        o.ortho, o.pan, self._view(o.view))
        look = mi.ScalarTransform4f().look_at(origin=[float(v) for v in origin], target=[float(v) for v in target],
                                              up=[float(v) for v in up])
        if o.ortho:
            half_w = scale * w / h
            return preview_sensor({"type": "orthographic", "to_world": look @ mi.ScalarTransform4f().scale(
                [half_w, half_w, 1])}, w, h), look
        return preview_sensor({"type": "perspective", "fov": scale, "fov_axis": "y", "to_world": look}, w, h), look

    def _view(self, view):
        """The Slicer view's vectors (the file's header read once a view)."""
        if getattr(self, "_views", None) is None:
            self._views = {}
        if view not in self._views:
            self._views[view] = volume_scene.view_vectors(os.path.abspath(self.opts.scene), view)
        return self._views[view]

    def size(self):
        return self.opts.size_wh

    def render_preview(self):
        """A preview frame of the current state (table / even steps, the film sized so that a
        preview takes about PREVIEW_TARGET_S)."""
        with self.lock:
            generation = self.generation
            W, H = self.size()
            k = min(1.0, self.preview_side / max(W, H))
            w, h = max(1, round(W * k)), max(1, round(H * k))
            sensor, look = self._sensor(w, h)
            self.params.apply({"to_world": np.array(look.matrix, np.float64).tolist()})
            d = self._integrator_dict(preview=True)
            if self._preview_integrator[0] != d:     # kept: it holds the TF's tables between frames
                self._preview_integrator = (d, mi.load_dict(d))
            integrator = self._preview_integrator[1]
            t0 = time.perf_counter()
            img = np.array(mi.render(self.scene, sensor=sensor, integrator=integrator), np.float32)
        seconds = time.perf_counter() - t0
        if (w, h) in self._preview_films:        # (a film's first frame compiled: not its cost)
            self._adapt(seconds, w * h)
        self._preview_films.add((w, h))
        return Frame(img, "preview", seconds, generation)

    def _adapt(self, seconds, pixels):
        """The next preview's film from the last ones' times (their median scaled to the
        target), the largest of PREVIEW_SIDES that meets it."""
        self.preview_times = (self.preview_times + [seconds / pixels])[-5:]
        per_pixel = float(np.median(self.preview_times))
        want = math.sqrt(PREVIEW_TARGET_S / max(per_pixel, 1e-12))
        fits = [side for side in PREVIEW_SIDES if side <= want]
        self.preview_side = min(fits[-1] if fits else PREVIEW_MIN, max(self.size()))

    def _integrator_dict(self, preview):
        o = self.opts
        d = {"type": "preint", "step_size": float(o.step)}
        if preview:                 # (a blend other than composite takes no segment kind: its own pieces)
            d.update(tf_eval="table", **({"segments": "even"} if composites(o.blend) else {}))
        for name, value in (("classification", o.classification), ("blend", o.blend),
                            ("shading", "phong" if o.lit else None)):
            if value is not None:
                d[name] = value
        if o.clip:
            d["clip_planes"] = " ".join(repr(v) for plane in o.clip for v in plane)
        return d

    def render_final(self, cancel=None):
        """The final frame of the current state: the saved scene's render.  ``cancel()``,
        asked between lane ranges, stops it (raising Cancelled) when true."""
        with self.lock:
            generation = self.generation
            text = self.xml()
        with self.render_lock:             # one final frame at a time (the page's, or Python's .image())
            return self._render_final(text, generation, cancel)

    def _render_final(self, text, generation, cancel):
        t0 = time.perf_counter()
        if self._final_cache[0] != text:
            scene = mi.load_string(text)
            self._final_cache = (text, scene)
        scene = self._final_cache[1]
        integrator = scene.integrator()

        stopped = []

        def progress(fraction):
            if self.generation != generation or (cancel is not None and cancel()):
                stopped.append(fraction)
                raise Cancelled()
        integrator.progress, integrator.progress_chunks = progress, FINAL_CHUNKS
        try:
            img = np.array(mi.render(scene), np.float32)
        except Exception:
            if stopped:        # mi.render's custom op wraps what the callback raised
                raise Cancelled() from None
            raise
        finally:
            integrator.progress = integrator.progress_chunks = None
        if self.generation != generation:
            raise Cancelled()
        return Frame(img, "final", time.perf_counter() - t0, generation)

    # -- saving ----------------------------------------------------------------------------
    def save_scene(self, path):
        """The scene as Mitsuba XML at ``path`` (and its TF beside it, ``NAME.tf.json``, when
        edited): ``preint render path`` gives the final frame."""
        stem = os.path.splitext(path)[0]
        text = self.xml(for_saving=stem + ".tf.json" if self.edited else None)
        tmp = path + ".part"
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, path)                  # whole or not at all
        return path

    def save_png(self, path, scale=1):
        """The final frame at ``scale`` times the view's size, as PNG."""
        if not (isinstance(scale, int) and 1 <= scale and max(self.size()) * scale <= MAX_SAVE):
            raise PreintError(f"scale: Save PNG writes at most {MAX_SAVE} pixels a side, got scale {scale}")
        w, h = self.size()
        with self.lock:
            text = self.xml(size_wh=(w * scale, h * scale))
        tmp = os.path.splitext(path)[0] + ".part.png"
        srgb8(np.array(mi.render(mi.load_string(text)), np.float32)).write(tmp)
        os.replace(tmp, path)                  # whole or not at all
        return path

    def close(self):
        import shutil
        shutil.rmtree(self.tmp, ignore_errors=True)


def check_choices(o):
    """The page's classification and blend among the registries' (None: the default)."""
    if o.classification is not None and o.classification not in CLASSIFICATIONS:
        raise PreintError(f"classification: one of {', '.join(CLASSIFICATIONS)}, got {str(o.classification)[:30]}")
    if o.blend is not None and o.blend not in BLENDS:
        raise PreintError(f"blend: one of {', '.join(BLENDS)}, got {str(o.blend)[:30]}")


def composites(blend):
    """Does the blend (a name, None: the default) composite segments (its trait)?"""
    return BLEND_KINDS.get(blend or Integral.name, Integral).composites


def preview_sensor(d, w, h):
    """The sensor of ``d`` with a w x h film and one sample a pixel at its centre."""
    return mi.load_dict(dict(d, film={"type": "hdrfilm", "width": w, "height": h, "rfilter": {"type": "box"}},
                             sampler={"type": "stratified", "sample_count": 1, "jitter": False}))


def srgb8(image):
    """A linear RGB frame as an 8-bit sRGB-encoded bitmap (what a PNG holds)."""
    return mi.Bitmap(np.ascontiguousarray(image[..., :3])).convert(mi.Bitmap.PixelFormat.RGB, mi.Struct.Type.UInt8,
                                                                   srgb_gamma=True)


def encode(image, fmt="jpeg", quality=85):
    """A linear RGB frame as sRGB-encoded PNG or JPEG bytes (Mitsuba's own writer)."""
    bmp = srgb8(image)
    stream = mi.MemoryStream()
    bmp.write(stream, mi.Bitmap.FileFormat.JPEG if fmt == "jpeg" else mi.Bitmap.FileFormat.PNG,
              quality if fmt == "jpeg" else -1)
    stream.seek(0)
    return stream.read(stream.size())
