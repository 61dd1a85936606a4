"""Front-to-back compositing of segments (C_i, alpha_i), and its adjoint.

The march hands each segment to a compositor, ``acc = acc.add(C_i, alpha_i, again)``;
it does not care which one.  :class:`Composite` is the primal sum

    C += T C_i,   T *= 1 - alpha_i.

:class:`AdjointComposite` replays the same march for derivatives (Mitsuba's radiative
backpropagation, as in ``prb.py``): with L = sum_i T_i C_i + T_end L_bg and R_i the radiance
still to come in front of segment i (R_0 = L, the primal, R_i+1 = R_i - T_i C_i),

    dL = sum_i  T_i dC_i - d(alpha_i) R_i+1 / (1 - alpha_i),

since T_i (1 - alpha_i) L_after,i = R_i+1.  Every term is local to its segment: the
derivative needs no tape, its memory does not grow with the number of steps.  ``again``
recomputes (C_i, alpha_i) with gradients enabled, inside the compositor's scope, from the
segment's end points (a Dr.Jit rule: the AD graph of a term and the
``backward_from`` / ``forward_to`` that consumes it must be recorded in the same scope --
a graph built in the loop body outside an ``if`` and consumed inside it gives no gradient).
The replay uses those values for its own sums too.  Alpha's derivative is taken where the
ray is not opaque (1 - alpha_i > 1e-6; early ray termination stops far before).
"""
import drjit as dr
import mitsuba as mi


def to_spectrum(C):
    """Linear RGB to the variant's spectrum (mono: luminance)."""
    return C if mi.is_rgb else mi.Spectrum(mi.luminance(C))


class Composite:
    """The primal: accumulated colour C and transmittance T."""
    DRJIT_STRUCT = {"C": mi.Color3f, "T": mi.Float}

    def __init__(self, C=None, T=None):
        self.C = mi.Color3f(0.0) if C is None else C
        self.T = mi.Float(1.0) if T is None else T

    def add(self, C_i, alpha_i, again=None):
        return Composite(self.C + self.T * C_i, self.T * (1.0 - alpha_i))


#: Below this transparency a segment's derivative through R / (1 - alpha) is dropped: the
#: ray is opaque there (early ray termination stops it long before, at 1e-3 by default).
MIN_TRANSPARENCY = 1e-6


class AdjointComposite:
    """The replay: C and T as in the primal, R the radiance still to come (Spectrum), δL
    the adjoint radiance of the ray (backward) or the accumulated tangent (forward).
    The mode is the class's (Dr.Jit rebuilds loop state through the plain constructor)."""
    DRJIT_STRUCT = {"C": mi.Color3f, "T": mi.Float, "R": mi.Spectrum, "δL": mi.Spectrum}
    mode = dr.ADMode.Backward

    @staticmethod
    def of(mode):
        return AdjointComposite if mode == dr.ADMode.Backward else ForwardComposite

    def __init__(self, C=None, T=None, R=None, δL=None):
        self.C = mi.Color3f(0.0) if C is None else C
        self.T = mi.Float(1.0) if T is None else T
        self.R = mi.Spectrum(0.0) if R is None else R
        self.δL = mi.Spectrum(0.0) if δL is None else δL

    def add(self, C_i, alpha_i, again):
        # the segment once, with gradients; its values serve the replay's own sums too (the
        # march's primal (C_i, alpha_i) is then unused, and Dr.Jit drops its lookups)
        with dr.resume_grad():
            C_ad, alpha_ad = again()
        C_i, alpha_i = dr.detach(C_ad), dr.detach(alpha_ad)
        R_next = self.R - to_spectrum(self.T * C_i)
        w = dr.select(1.0 - alpha_i > MIN_TRANSPARENCY, R_next / dr.maximum(1.0 - alpha_i, MIN_TRANSPARENCY), 0.0)
        δL = self.δL
        with dr.resume_grad():
            y = to_spectrum(self.T * C_ad) - alpha_ad * w          # T, w: constants of the replay
            if self.mode == dr.ADMode.Backward:
                dr.backward_from(self.δL * y, flags=dr.ADFlag.ClearEdges | dr.ADFlag.AllowNoGrad)
            else:
                δL = δL + dr.forward_to(y, flags=dr.ADFlag.ClearEdges | dr.ADFlag.AllowNoGrad)
        return type(self)(self.C + self.T * C_i, self.T * (1.0 - alpha_i), R_next, δL)


class ForwardComposite(AdjointComposite):
    mode = dr.ADMode.Forward
