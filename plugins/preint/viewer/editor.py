"""The TF as the viewer's editor holds it: colour nodes (s, sRGB display colour) and opacity
nodes (s, opacity per unit distance, ParaView's midpoint and sharpness) over the normalised
scalar s, in a preset's colour space.  It becomes the renderer's piecewise-linear TF the way a
ParaView preset does (``paraview.preset_curve``, its x taken as s), so an edited TF is
rendered exactly as the same points in a preset file would be."""
import numpy as np

from .. import paraview
from ..errors import PreintError
from ..tf import TransferFunction

#: Most nodes of either kind the editor takes from the page (a hostile message sent 10^6)
MAX_NODES = 256
#: Most nodes taken from a TF given as points (a preset sampled into hundreds): every k-th kept
SHOWN_NODES = 32


class EditorTF:
    def __init__(self, color, opacity, space="RGB", unit_distance=1.0):
        """``color``: (n, 4) rows s, r, g, b (display sRGB in [0, 1]); ``opacity``: (m, 4)
        rows s, o, midpoint, sharpness; ``unit_distance``: the world length an opacity holds over."""
        self.color = check_nodes(color, 4, "color nodes")
        self.opacity = check_nodes(opacity, 4, "opacity nodes")
        if np.any((self.color[:, 1:] < 0) | (self.color[:, 1:] > 1)):
            raise PreintError("color nodes: colours must lie in [0, 1]")
        if np.any((self.opacity[:, 1] < 0) | (self.opacity[:, 1] > 1)):
            raise PreintError("opacity nodes: opacities must lie in [0, 1]")
        self.opacity[:, 2:] = np.clip(self.opacity[:, 2:], 0.0, 1.0)
        self.space = space if space in paraview.COLOR_SPACES else "RGB"
        self.unit_distance = float(unit_distance)

    # -- from what the medium was given ------------------------------------------------
    @classmethod
    def from_preset(cls, preset, placement):
        """A ParaView / Slicer preset (a dict) as the medium placed it (``tf_placement``): its
        x mapped onto s as ``paraview.preset_curve`` maps it."""
        rgb = np.asarray(preset["RGBPoints"], np.float64).reshape(-1, 4)
        op = preset.get("Points")
        op = np.array([[rgb[0, 0], 0.0, 0.5, 0.0], [rgb[-1, 0], 1.0, 0.5, 0.0]]) if op is None else \
            np.asarray(op, np.float64).reshape(-1, 4)
        x_lo, x_hi = min(rgb[0, 0], op[0, 0]), max(rgb[-1, 0], op[-1, 0])
        s_lo, s_hi = placement["s_range"]
        if preset.get("Absolute") and placement.get("s_of_x") is not None:
            s_lo, s_hi = float(placement["s_of_x"](x_lo)), float(placement["s_of_x"](x_hi))
        to_s = lambda x: s_lo + (x - x_lo) / (x_hi - x_lo) * (s_hi - s_lo)
        color, opacity = rgb.copy(), op.copy()
        color[:, 0], opacity[:, 0] = to_s(rgb[:, 0]), to_s(op[:, 0])
        return cls(color, opacity, preset.get("ColorSpace", "RGB"), placement["unit_distance"])

    @classmethod
    def from_tf(cls, tf, unit_distance):
        """A TF given as points (linear RGB, extinction): every k-th point (at most
        SHOWN_NODES, the ends kept), colours shown as sRGB, opacity over ``unit_distance``."""
        n = len(tf.points)
        keep = np.unique(np.round(np.linspace(0, n - 1, min(n, SHOWN_NODES))).astype(int))
        s = tf.points[keep]
        rgb = paraview.linear_to_srgb(np.clip(tf.color[keep], 0, 1))
        o = -np.expm1(-tf.extinction[keep] * unit_distance)
        return cls(np.column_stack([s, rgb]), np.column_stack([s, o, np.full(len(s), 0.5), np.zeros(len(s))]),
                   "RGB", unit_distance)

    # -- to the renderer ----------------------------------------------------------------
    def preset(self):
        """The nodes as a ParaView preset over s."""
        return {"Name": "edited in preint view", "ColorSpace": self.space,
                "RGBPoints": self.color.ravel().tolist(), "Points": self.opacity.ravel().tolist()}

    def transfer_function(self):
        """The renderer's TF: the preset over s, its x taken as s (identity placement)."""
        lo = min(self.color[0, 0], self.opacity[0, 0])
        hi = max(self.color[-1, 0], self.opacity[-1, 0])
        if not hi > lo:
            raise PreintError("TF: the nodes span no range of values; move one")
        return TransferFunction.from_preset(self.preset(), (lo, hi), self.unit_distance, "the edited TF",
                                            color_space="srgb")

    # -- the page's editor: x in the data's raw values ------------------------------------
    def widget_nodes(self, raw_of_s):
        """(colorNodes, opacityNodes) as trame's colour/opacity editor takes them."""
        color = [[float(raw_of_s(r[0])), [float(v) for v in r[1:]]] for r in self.color]
        opacity = [[float(raw_of_s(r[0])), float(r[1])] for r in self.opacity]
        return color, opacity

    def with_widget_nodes(self, color_nodes, opacity_nodes, s_of_raw):
        """A new EditorTF of the editor's nodes (checked: at most MAX_NODES each, finite,
        colours and opacities in [0, 1]); an opacity node keeps the midpoint and sharpness of
        the node it replaces."""
        color = np.array([[_number(n, 0)] + _rgb(n) for n in _nodes(color_nodes, "color nodes")])
        nodes = _nodes(opacity_nodes, "opacity nodes")
        opacity = np.zeros((len(nodes), 4))
        for i, n in enumerate(nodes):
            opacity[i, :2] = _number(n, 0), _number(n, 1)
            opacity[i, 2:] = self.opacity[i, 2:] if i < len(self.opacity) else (0.5, 0.0)
        color[:, 0] = s_of_raw(color[:, 0])
        opacity[:, 0] = s_of_raw(opacity[:, 0])
        return EditorTF(color[np.argsort(color[:, 0], kind="stable")], opacity[np.argsort(opacity[:, 0], kind="stable")],
                        self.space, self.unit_distance)


def check_nodes(a, width, what):
    a = np.array(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != width or not 2 <= len(a) <= MAX_NODES:
        raise PreintError(f"{what}: needs 2 to {MAX_NODES} nodes, got {len(a) if a.ndim else 0}")
    if not np.all(np.isfinite(a)):
        raise PreintError(f"{what}: NaN or infinite values")
    if np.any(np.diff(a[:, 0]) < 0):
        raise PreintError(f"{what}: positions must be sorted")
    return a


def _nodes(nodes, what):
    if not isinstance(nodes, (list, tuple)) or not 2 <= len(nodes) <= MAX_NODES:
        n = len(nodes) if isinstance(nodes, (list, tuple)) else type(nodes).__name__
        raise PreintError(f"{what}: needs 2 to {MAX_NODES} nodes, got {n}")
    for n in nodes:
        if not isinstance(n, (list, tuple)) or len(n) != 2:
            raise PreintError(f"{what}: a node is [value, colour or opacity], got {str(n)[:40]}")
    return nodes


def _number(node, i):
    v = node[i]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or abs(v) > 1e30:
        raise PreintError(f"TF node: expected a finite number, got {str(v)[:40]}")
    return float(v)


def _rgb(node):
    c = node[1]
    if not isinstance(c, (list, tuple)) or len(c) < 3:
        raise PreintError(f"color nodes: a colour is [r, g, b], got {str(c)[:40]}")
    return [_number(c, k) for k in range(3)]
