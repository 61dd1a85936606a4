"""mitsuba-preint: pre-integrated direct volume rendering as Mitsuba 3 plugins.

``import preint`` registers the ``preint`` integrator and the ``tfmedium`` medium
for the Mitsuba variant already set (an LLVM or CUDA RGB/mono variant).  It
never sets a variant.  After switching variants, call :func:`preint.register`.
"""
import importlib

import mitsuba as mi

from .errors import PreintError

__all__ = ["PreintError", "register"]

__version__ = "0.1.0"
#: in import order: a module is reloaded after those it binds variant types from
_PLUGIN_MODULES = ("props", "tf", "medium", "shading", "scattering", "iso", "segments", "classify", "compositing",
                   "march", "macrogrid", "settings", "scene", "render", "integrator", "dtemission")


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


_registered_variant = None
register()
