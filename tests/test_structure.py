"""The package's shape (issues 23 and 35): sizes that keep it readable, layers that point
down (no import cycle, the library never imports its command line), options compared by
name only where they are read (settings.py), one compositing loop, and a mode or a segment
kind added as one class and a registry entry -- shown by adding toy ones here and
rendering them against closed forms."""
import ast
import collections
import pathlib

import mitsuba as mi
import numpy as np
import pytest

from helpers import ortho_z, preint_integrator, render, scene, write_tf
from preint import blend, classify, scattering, segments, shading, tables, tfeval

PACKAGE = pathlib.Path(classify.__file__).resolve().parents[1]        # plugins/
SCRIPTS = PACKAGE.parent / "scripts"
MODE_NAMES = set(classify.MODES)
#: every option value the registries know: modes, segment kinds, blends, TF evaluations,
#: shading, scattering and shadow models, table kinds
OPTION_NAMES = (MODE_NAMES | set(segments.SEGMENTS) | set(blend.BLENDS) | set(tfeval.TF_EVALS) | set(shading.SHADING)
                | set(scattering.SCATTERING) | set(scattering.SHADOWS) | set(tables.KINDS))


def modules(root=PACKAGE):
    return sorted(p for p in root.rglob("*.py") if "egg-info" not in str(p))


def nodes(kind, root=PACKAGE):
    for path in modules(root):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, kind):
                yield path, node


def test_sizes():
    """No module over 600 lines, no function over 90, no class over 450, in plugins/ and
    scripts/."""
    for root in (PACKAGE, SCRIPTS):
        assert [(p.name, n) for p in modules(root) if (n := len(p.read_text().splitlines())) > 600] == []
        long = [(p.name, n.name, n.end_lineno - n.lineno + 1) for p, n in nodes((ast.FunctionDef, ast.ClassDef), root)
                if n.end_lineno - n.lineno + 1 > (450 if isinstance(n, ast.ClassDef) else 90)]
        assert long == []


def module_name(path):
    parts = path.relative_to(PACKAGE).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph():
    """module -> the package's modules it imports, imports inside functions included (they
    hide a cycle, they do not remove it); ``from pkg import sub`` is an edge to ``pkg.sub``."""
    names = {module_name(p): p for p in modules()}
    graph = collections.defaultdict(set)
    for name, path in names.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for n in ast.walk(ast.parse(path.read_text())):
            if isinstance(n, ast.Import):
                graph[name] |= {a.name for a in n.names if a.name in names}
            elif isinstance(n, ast.ImportFrom):
                base = package.split(".")[:len(package.split(".")) - (n.level - 1)] if n.level else []
                mod = ".".join(base + ([n.module] if n.module else [])) if n.level else n.module
                subs = {f"{mod}.{a.name}" for a in n.names} & set(names)
                graph[name] |= subs
                if mod in names and mod != name and len(subs) < len(n.names):
                    graph[name].add(mod)
    return graph


def test_no_import_cycle():
    graph = import_graph()
    assert len(graph) > 30, sorted(graph)             # the scan saw the package
    cycles, state = [], {}

    def visit(v, path):
        state[v] = "open"
        for w in sorted(graph[v]):
            if state.get(w) == "open":
                cycles.append(path[path.index(w):] + [w])
            elif w not in state:
                visit(w, path + [w])
        state[v] = "done"
    for v in sorted(graph):
        if v not in state:
            visit(v, [v])
    assert cycles == []


def test_the_library_never_imports_its_command_line():
    graph = import_graph()
    assert {"preint_cli.cluster", "preint.distributed"} <= set(graph)
    assert [(m, sorted(d)) for m, d in graph.items() if m.split(".")[0] == "preint"
            and any(x.startswith("preint_cli") for x in d)] == []


def compared_names(names):
    """(file, line) of each comparison with one of ``names`` as a literal (==, !=, in a tuple)."""
    def literal(node):
        consts = [node] if isinstance(node, ast.Constant) else list(getattr(node, "elts", []))
        return {c.value for c in consts if isinstance(c, ast.Constant) and isinstance(c.value, str)} & names
    return [(p.name, n.lineno) for p, n in nodes(ast.Compare) if any(literal(c) for c in [n.left] + n.comparators)]


def test_no_branch_on_a_mode_name():
    assert len(compared_names(MODE_NAMES)) <= 3


def test_options_are_compared_by_name_only_where_they_are_read():
    """Outside settings.py an option is an object with its traits: at most 3 comparisons
    with an option's name in the whole package (measured: 0)."""
    found = [f for f in compared_names(OPTION_NAMES) if f[0] != "settings.py"]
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
