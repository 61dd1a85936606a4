"""The XML examples in the plugins' docstrings load, so they cannot rot."""
import re

import mitsuba as mi
import numpy as np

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
