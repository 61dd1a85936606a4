"""The smallest Dr.Jit ray marcher: the throughput baseline for scripts/bench.py.

One symbolic loop per ray, dr.Texture3f trilinear scalar, a 1-D TF texture (post) or a
2-D pre-integration table (preint), front-to-back compositing, no early termination, no
skipping, no last-segment rescaling: what any marcher must do at least.  Same volume,
rays and step as the production integrator it is compared with.
"""
import drjit as dr
import mitsuba as mi


def march(vol_tex, tf_tex, o, w, t0, t1, d, n, table=None):
    """Radiance (Color3f) and transmittance along o + t w (unit-cube coordinates)."""
    coord = lambda s: (s * (n - 1) + 0.5) / n

    def cond(t, s_f, C, T):
        return t < t1

    def body(t, s_f, C, T):
        t_b = dr.minimum(t + d, t1)
        s_b = vol_tex.eval(o + t_b * w)[0]
        if table is None:
            v = tf_tex.eval(mi.Point1f(coord(s_f)))
            alpha = 1.0 - dr.exp(-v[0] * (t_b - t))
            C_i = mi.Color3f(v[1], v[2], v[3]) * alpha
        else:
            v = table.eval(mi.Point2f(coord(s_b), coord(s_f)))
            alpha, C_i = v[3], mi.Color3f(v[0], v[1], v[2])
        return t_b, s_b, C + T * C_i, T * (1.0 - alpha)

    s0 = vol_tex.eval(o + t0 * w)[0]
    t, _, C, T = dr.while_loop((mi.Float(t0), s0, mi.Color3f(0.0), mi.Float(1.0)), cond, body,
                               label="baseline_march")
    return C, T
