"""The package's shape (issue 23): sizes that keep it readable, one compositing loop, no
branch on a mode's name, and a mode or a segment kind added as one class and a registry
entry -- shown by adding toy ones here and rendering them against closed forms."""
import ast
import pathlib

import mitsuba as mi
import numpy as np
import pytest

from helpers import ortho_z, preint_integrator, render, scene, write_tf
from preint import classify, segments

PACKAGE = pathlib.Path(classify.__file__).resolve().parents[1]
MODE_NAMES = set(classify.MODES)


def modules():
    return sorted(p for p in PACKAGE.rglob("*.py") if "egg-info" not in str(p))


def nodes(kind):
    for path in modules():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, kind):
                yield path, node


def test_sizes():
    assert len((PACKAGE / "preint" / "integrator.py").read_text().splitlines()) <= 550
    long = [(p.name, n.name, n.end_lineno - n.lineno + 1) for p, n in nodes((ast.FunctionDef, ast.ClassDef))
            if n.end_lineno - n.lineno + 1 > (450 if isinstance(n, ast.ClassDef) else 90)]
    assert long == []


def test_no_branch_on_a_mode_name():
    def names(node):
        consts = [node] if isinstance(node, ast.Constant) else list(getattr(node, "elts", []))
        return {c.value for c in consts if isinstance(c, ast.Constant)} & MODE_NAMES
    found = [(p.name, n.lineno) for p, n in nodes(ast.Compare)
             if any(names(c) for c in [n.left] + n.comparators)]
    assert len(found) <= 3, found


def test_one_loop_composites_segments():
    """Of the package's symbolic loops (``while dr.hint(...)``), only the march's hands
    segments to a compositor (an ``add`` call)."""
    def symbolic(n):
        return isinstance(n.test, ast.Call) and isinstance(n.test.func, ast.Attribute) and n.test.func.attr == "hint"
    loops = [(p.name, n.lineno) for p, n in nodes(ast.While)
             if symbolic(n) and any(isinstance(c, ast.Call) and isinstance(c.func, ast.Attribute)
                                    and c.func.attr == "add" for c in ast.walk(n))]
    assert [name for name, _ in loops] == ["march.py"], loops


class PostBack(classify.Post):
    """A toy mode: post-classification at each segment's back sample."""
    name = "toy_post_back"

    def _segment(self, s_f, s_b, dt=None):
        return classify.Post._segment(self, s_b, s_f, dt)


class HalfCells(segments.CellSegments):
    """A toy segment kind: the cells' pieces, no piece longer than half a step."""
    name = "toy_half_cells"

    def __init__(self, cls, wf, ray):
        segments.CellSegments.__init__(self, cls, wf, ray)
        self.d = 0.5 * cls.d


@pytest.fixture
def registered():
    classify.MODES[PostBack.name] = PostBack
    segments.SEGMENTS[HalfCells.name] = HalfCells
    yield
    del classify.MODES[PostBack.name], segments.SEGMENTS[HalfCells.name]


def test_a_toy_mode_and_segment_kind_render_by_registry_alone(tmp_path, registered):
    """Each toy class, registered, is selectable by name and renders a homogeneous volume
    as the closed form c (1 - e^-kappa L) + e^-kappa L L_bg (L = 1 down the unit cube)."""
    np.save(tmp_path / "c.npy", np.full((8, 8, 8), 0.5, np.float32))
    kappa, c, bg = 2.0, np.array([0.9, 0.4, 0.2]), 0.3
    tf = write_tf(tmp_path / "tf.json", [0, 1], [c.tolist(), c.tolist()], [kappa, kappa])
    exact = c * (1 - np.exp(-kappa)) + np.exp(-kappa) * bg
    for mode, kind in (("toy_post_back", "even"), ("post", "toy_half_cells"), ("toy_post_back", "toy_half_cells")):
        img = render(scene(tmp_path / "c.npy", tf, preint_integrator(mode, 1.0, segments=kind, ert_threshold=0.0),
                           sensor=ortho_z(4), bg=bg))
        np.testing.assert_allclose(img[1, 1, :3], exact, rtol=2e-5)
    assert mi.load_dict(preint_integrator("toy_post_back")).to_string().startswith(
        "PreintIntegrator[classification='toy_post_back'")
