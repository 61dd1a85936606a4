"""How a classifier evaluates the TF: the strategies a mode is given (``tf_eval``).

* ``TableTF`` ("table"): the N-entry TF every mode reads and the mode's own tables for
  the step d (``Classifier.build``); a segment is the mode's table form (``_segment``,
  ``_parts``, ``_piece``).
* ``ExactTF`` ("exact", the default): the TF's control points (``exact.LinearTF``); a
  segment is the mode's exact form (``_exact_segment``, ``_exact_parts``) and a cubic
  piece is cut at its control-point crossings (``exact.piece``) when the mode has an
  exact linear part; no table is built.

A mode is written once against this interface and never asks which strategy it has.
"""
import drjit as dr
import mitsuba as mi

from . import exact as exact_tf, tables


def texture1d(table):
    return mi.Texture1f(table if isinstance(table, mi.TensorXf) else mi.TensorXf(table), filter_mode=dr.FilterMode.Linear,
                        wrap_mode=dr.WrapMode.Clamp)


_warned = set()


def warn_under_resolution(tf, n):
    """Say so (once per TF and size) when N entries lose more than 5 % of the TF's
    extinction integral: a narrow peak between entries renders as nothing."""
    if (tf.key, n) in _warned:
        return
    _warned.add((tf.key, n))
    err, suggest = tables.under_resolution(tf, n)
    if err > 0.05:
        mi.Log(mi.LogLevel.Warn, f"table_size: {n} entries under-resolve the TF ({tf.source}): the "
               f"tabulated extinction integral is off by {100 * err:.0f} %; table_size {suggest} resolves "
               f"its narrowest feature")


class TableTF:
    """The N-entry TF (linear between entries at j / (N - 1)) and the mode's tables."""
    name = "table"
    exact = False

    def __init__(self, cls, tf, ad, max_table_bytes, cubic):
        n = cls.n
        self.n = n
        self.table = tables.get_table("tf", tf, n)
        warn_under_resolution(tf, n)
        self.tex = texture1d(cls.table("tf", tf, n))

    @staticmethod
    def prepare(cls, tf, ad, max_table_bytes, cubic):
        """The mode's own tables, once the classifier holds this strategy."""
        cls.build(tf, max_table_bytes, ad, cubic)

    def __call__(self, s, active=True):
        """(kappa, c) at s, zero where not ``active`` (no memory traffic there, and no
        scatter in a derivative pass)."""
        v = self.tex.eval(mi.Point1f(tables.coord(s, self.n)), active)
        return v[0], mi.Color3f(v[1], v[2], v[3])

    def positive_bins(self):
        """Per table bin [s_j, s_j+1]: does the N-entry kappa exceed zero anywhere on it
        (linear between entries)?"""
        kappa = self.table[:, 0]
        return (kappa[:-1] > 0) | (kappa[1:] > 0)

    def control_points(self, tf):
        """The TF's control points, for what classifies a statistic exactly (blend.py)."""
        return exact_tf.LinearTF(tf)

    @staticmethod
    def segment(cls, s_f, s_b, dt):
        return cls._segment(s_f, s_b, dt)

    @staticmethod
    def parts(cls, s_f, s_b, dt):
        return cls._parts(s_f, s_b, dt)

    @staticmethod
    def piece(cls, cubic, dt, K, j=None):
        return cls._piece(cubic, dt, K)

    @staticmethod
    def piece_cut(cls, K):
        """None: a table's piece is never cut (``ExactTF.piece_cut``)."""
        return None


class ExactTF:
    """The TF's control points: every length and every linear part taken exactly."""
    name = "exact"
    exact = True

    def __init__(self, cls, tf, ad, max_table_bytes, cubic):
        self.n = cls.n
        self.ltf = ad.linear_tf(tf) if ad is not None else exact_tf.LinearTF(tf)

    @staticmethod
    def prepare(cls, tf, ad, max_table_bytes, cubic):
        """What the mode needs beside the control points (pre: its classified voxels)."""
        cls.build_exact(tf, ad)

    def __call__(self, s, active=True):
        return self.ltf(s)

    def positive_bins(self):
        """The TF's own kappa on N - 1 bins (control points inside a bin counted)."""
        return self.ltf.positive_bins(self.n - 1)

    def control_points(self, tf):
        return self.ltf

    def segment(self, cls, s_f, s_b, dt):
        return cls._exact_segment(self.ltf, s_f, s_b, dt)

    def parts(self, cls, s_f, s_b, dt):
        return cls._exact_parts(self.ltf, s_f, s_b, dt)

    def piece(self, cls, cubic, dt, K, j=None):
        """Cut at the cubic's control-point crossings, each part exact, where the mode has an
        exact linear part; else (post, pre) K equal parts of the mode's own segment."""
        if cls.linear_part is None:
            return cls._piece(cubic, dt, K)
        return exact_tf.piece(self.ltf, cubic, dt, K, type(cls).linear_part, type(cls).curved_part, j)

    def piece_cut(self, cls, K):
        """``cut(cubic, u_a) -> (u_b, j, x_j, x_j1)``: where a cell piece's part that begins at u_a
        ends, at its next control-point crossing (``LinearTF.first_crossing``), for the march to
        composite the rest in its next iteration, and the TF interval the part lies in, with its
        ends; None where the mode's piece is not its exact parts composited (post, pre; K > 1)."""
        if cls.linear_part is None or K != 1:
            return None
        return self.ltf.first_crossing


#: tf_eval's values -> their strategies
TF_EVALS = {s.name: s for s in (ExactTF, TableTF)}
