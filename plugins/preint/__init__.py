"""mitsuba-preint: pre-integrated direct volume rendering as Mitsuba 3 plugins.

``import preint`` registers the ``preint`` integrator and the ``tfmedium`` medium
for the Mitsuba variant already set (an LLVM or CUDA RGB/mono variant).  It
never sets a variant.  After switching variants, call :func:`preint.register`.
"""
import importlib

import mitsuba as mi

from .errors import PreintError

__all__ = ["PreintError", "check", "register", "registered_variant", "view"]

__version__ = "0.1.0"
#: in import order: a module is reloaded after those it binds variant types from
_PLUGIN_MODULES = ("props", "tf", "gradient_opacity", "medium", "shading", "scattering", "iso", "segments",
                   "blend", "tfeval", "classify", "classifier_cache", "compositing", "march", "macrogrid", "settings",
                   "scene", "render", "integrator", "dtemission")


def register():
    """(Re)build and register the plugins for the current Mitsuba variant."""
    variant = mi.variant()
    if variant is None:
        raise ImportError("preint: no Mitsuba variant is set; call mi.set_variant('llvm_ad_rgb') "
                          "(or another LLVM/CUDA RGB or mono variant) before importing preint")
    if variant.startswith("scalar"):
        raise ImportError(f"preint: variant '{variant}' is scalar; preint needs a vectorised "
                          f"variant such as 'llvm_ad_rgb' or 'llvm_ad_mono'")
    if "spectral" in variant or "polarized" in variant:
        raise ImportError(f"preint: variant '{variant}' is not supported; use an RGB or mono variant")
    # Plugin classes derive from the variant's mi.Medium / mi.SamplingIntegrator:
    # (re)import their modules so they bind to the variant now active.
    for name in _PLUGIN_MODULES:
        mod = importlib.import_module(f"{__name__}.{name}")
        if getattr(mod, "_variant", variant) != variant:
            mod = importlib.reload(mod)
        mod._variant = variant
    global _registered_variant
    _registered_variant = variant


def check(scene, params=None, sensor=0, spp=0):
    """Raise, as a :class:`PreintError` of one line, what a render of ``scene`` (and, with
    ``params``, its derivative pass) would refuse: the cube/medium pairing, the film, spp,
    the step, the emitters, and the parameters whose gradients are enabled.

    ``mi.render(scene, params)`` runs the integrator inside Dr.Jit's custom op, which
    re-raises any error as "error while performing a custom differentiable operation"
    with ours as its cause; Mitsuba calls nothing of a plugin's before that op, nor when
    it loads a scene.  This is the same check, outside it."""
    from . import adjoint
    from .scene import find_tfmedium
    integrator = scene.integrator()
    if not getattr(integrator, "is_preint", False):
        find_tfmedium(scene, "check")
        return
    if isinstance(sensor, int):
        sensor = scene.sensors()[sensor]
    vol, _, _ = integrator.check_render(scene, sensor, spp)
    if params is not None:
        adjoint.check_parameters(params)
        if adjoint.wanted(vol):
            adjoint.check_integrator(integrator.settings, scene)


def view(volume, **options):
    """The interactive viewer of ``volume`` (a volume file, with ``preint render``'s volume
    options as keywords: ``preset="CT-Bone"``, ``size="384x384"``, ...; or a Mitsuba scene
    file with one tfmedium, its camera, film and TF the start): served on 127.0.0.1 with a
    token, shown inline in Jupyter; returns a :class:`preint.viewer.Viewer` (``.scene()``,
    ``.image()``, ``.tf``, ``.url``, ``.stop()``).  Needs the ``view`` extra (trame)."""
    from .viewer import Viewer
    return Viewer(volume, **options)


def registered_variant():
    """The variant the plugins were last registered for (None before the first)."""
    return _registered_variant


_registered_variant = None
register()
