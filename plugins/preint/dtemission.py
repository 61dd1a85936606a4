"""The ``dtemission`` integrator: an unbiased delta-tracking estimate of the model's I."""
import drjit as dr
import mitsuba as mi

from .compositing import to_spectrum
from .scene import background, find_tfmedium
from .props import get_int


class DeltaTrackingEmission(mi.SamplingIntegrator):
    r"""
    .. _integrator-dtemission:

    Delta-tracking emission reference (:monosp:`dtemission`)
    --------------------------------------------------------

    .. pluginparameters::

     * - max_collisions
       - |int|
       - Bound on null collisions per path (a safety net; the estimate is unbiased when
         it is not reached). (Default: 100000)

    Walks each camera ray through the scene's ``tfmedium`` with Mitsuba's own free-flight
    sampling (``Medium.sample_interaction`` with the medium's majorant).  A tentative
    collision is real with probability sigma_t / majorant; there the path scores
    c(s(x)) of the exact TF and ends; null collisions continue; an escaping path scores
    the background.  The first real collision has density kappa T, so the mean is
    I = int kappa c T + T L_bg: unbiased for the emission-absorption model, and sharing no
    code with the ray marcher's tables or compositing.

    .. tabs::
        .. code-tab:: xml

            <integrator type="dtemission"/>
    """

    def __init__(self, props):
        mi.SamplingIntegrator.__init__(self, props)
        self.max_collisions = get_int(props, "max_collisions", 100000)

    @dr.syntax
    def sample(self, scene, sampler, ray, medium=None, active=True):
        vol = find_tfmedium(scene, "dtemission")
        majorant = vol.majorant
        active = mi.Bool(active)
        ray = mi.Ray3f(ray)
        L = mi.Color3f(0.0)
        escaped = mi.Bool(False)
        n = mi.UInt32(0)
        walking = mi.Bool(active)
        while dr.hint(walking, label="dtemission"):
            mei = vol.sample_interaction(ray, sampler.next_1d(walking), mi.UInt32(0), walking)
            inside = walking & mei.is_valid()
            escaped |= walking & ~inside
            kappa, c = vol.eval_exact(mei.p)
            real = inside & (sampler.next_1d(inside) * majorant < kappa)
            L = dr.select(real, c, L)
            ray.o = dr.select(inside, mei.p, ray.o)   # null collision: go on from here
            n += 1
            walking = inside & ~real & (n < self.max_collisions)
        result = to_spectrum(L) + dr.select(escaped, background(scene, ray, active), 0.0)
        return result, active, []

    def aov_names(self):
        return []

    def to_string(self):
        return f"DeltaTrackingEmission[max_collisions={self.max_collisions}]"


mi.register_integrator("dtemission", lambda props: DeltaTrackingEmission(props))
