"""The XML examples in the plugins' docstrings load, so they cannot rot, and every property
the plugins read is documented in their docstrings and the README."""
import ast
import pathlib
import re

import mitsuba as mi
import numpy as np
import pytest

from helpers import write_tf
from preint.dtemission import DeltaTrackingEmission
from preint.integrator import PreintIntegrator
from preint.medium import TFMedium


def xml_examples(cls):
    doc = cls.__doc__
    blocks = re.findall(r"\.\. code-tab:: xml\n\n(.*?)(?:\n\s*\n|\Z)", doc, re.S)
    assert blocks, cls.__name__
    return [b.strip() for b in blocks]


def test_integrator_examples_load():
    for cls in (PreintIntegrator, DeltaTrackingEmission):
        for xml in xml_examples(cls):
            integ = mi.load_string(f'<scene version="3.0.0">{xml}</scene>').integrator()
            assert type(integ).__name__ == cls.__name__


def test_medium_example_loads(tmp_path, monkeypatch):
    np.save(tmp_path / "volume.npy", np.full((4, 4, 4), 0.5, np.float32))
    write_tf(tmp_path / "tf.json", [0, 1], [[1, 1, 1]] * 2, [1, 1])
    monkeypatch.chdir(tmp_path)
    (xml,) = xml_examples(TFMedium)
    sc = mi.load_string(f'<scene version="3.0.0"><integrator type="preint"/>{xml}</scene>')
    m = sc.shapes()[0].interior_medium()
    assert getattr(m, "is_tfmedium", False) and m.scalar.shape == (4, 4, 4)
    bb = sc.shapes()[0].bbox()
    np.testing.assert_allclose([bb.min.x, bb.max.z], [0.0, 1.0], atol=1e-6)   # covers the unit cube


# -- every property the code reads is documented -----------------------------------
PACKAGE = pathlib.Path(__import__("preint").__file__).parent
README = PACKAGE.parents[1] / "README.md"
#: where each plugin's properties are read
READERS = {PreintIntegrator: ("settings.py", "shading.py", "integrator.py"),
           TFMedium: ("medium.py", "gradient_opacity.py", "volume.py", "texture.py")}


def properties_read(files):
    """The property names read from ``props`` in ``files``: the name after ``props`` in a
    call (``get_float(props, "x", default)``; every name for ``_one_of(props, "x", "y")``),
    looked up (``props["x"]``) or tested (``"x" in props``), and the Phong coefficients'
    table (read in a loop over its keys)."""
    from preint import shading
    names = set()
    for name in files:
        for n in ast.walk(ast.parse((PACKAGE / name).read_text())):
            if isinstance(n, ast.Call) and n.args and isinstance(n.args[0], ast.Name) and n.args[0].id == "props":
                every = isinstance(n.func, ast.Attribute) and n.func.attr == "_one_of"
                names |= {a.value for a in (n.args[1:] if every else n.args[1:2])
                          if isinstance(a, ast.Constant) and isinstance(a.value, str)}
            elif isinstance(n, ast.Subscript) and isinstance(n.value, ast.Name) and n.value.id == "props" \
                    and isinstance(n.slice, ast.Constant):
                names.add(n.slice.value)
            elif isinstance(n, ast.Compare) and isinstance(n.left, ast.Constant) and isinstance(n.left.value, str) \
                    and any(isinstance(c, ast.Name) and c.id == "props" for c in n.comparators):
                names.add(n.left.value)
    if "shading.py" in files:
        names |= set(shading.DEFAULTS)
    return names


def documented_in_docstring(cls):
    """Names in the rows (``* - a, b``) of the plugin's ``pluginparameters`` table."""
    rows = re.findall(r"^\s*\* - (.+)$", cls.__doc__, re.M)
    return {name.strip() for row in rows for name in row.split(",")}


def documented_in_readme():
    """Names in the first cell of the README's tables (``| `a`, `b` | ...``)."""
    rows = re.findall(r"^\| ([^|]+) \|", README.read_text(), re.M)
    return {m for row in rows for m in re.findall(r"`([a-z_]+)`", row)}


@pytest.mark.parametrize("cls", list(READERS), ids=lambda c: c.__name__)
def test_every_property_read_is_documented(cls):
    """Each property the plugin reads has a row in its docstring's table and in one of the
    README's tables (a new property without docs fails here)."""
    read = properties_read(READERS[cls])
    assert len(read) > 15, read                   # the scan found the readers
    assert sorted(read - documented_in_docstring(cls)) == []
    assert sorted(read - documented_in_readme()) == []
