import os

import mitsuba as mi
import pytest

mi.set_variant("llvm_ad_rgb")
import preint  # noqa: E402  (registers the plugins for the variant above)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED_DATA = os.path.join(os.path.dirname(ROOT), "shared", "data")


@pytest.fixture(params=["llvm_ad_rgb", "llvm_ad_mono"])
def variant(request):
    """Run a test in each supported variant, then restore the default one."""
    mi.set_variant(request.param)
    preint.register()
    yield request.param
    mi.set_variant("llvm_ad_rgb")
    preint.register()


@pytest.fixture(scope="session")
def generated(tmp_path_factory):
    from preint import synthetic
    return synthetic.ensure_generated(str(tmp_path_factory.mktemp("generated")))
