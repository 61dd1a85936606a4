import os

import mitsuba as mi
import pytest

mi.set_variant("llvm_ad_rgb")
import preint  # noqa: E402  (registers the plugins for the variant above)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHARED_DATA = os.path.join(os.path.dirname(ROOT), "shared", "data")


def shared_file(name):
    """Path of a real volume in ../shared/data; skips the test, saying why, in a clone
    that has no ../shared beside it (as a user's clone has none)."""
    path = os.path.join(SHARED_DATA, name)
    if not os.path.isfile(path):
        pytest.skip(f"needs ../shared/data/{name}, which a lone clone does not have")
    return path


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
