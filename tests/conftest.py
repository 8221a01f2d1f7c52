import os
import pathlib
import sys

import pytest
from hypothesis import settings

import lumo  # noqa: F401  (activates the variant and registers the plugins)

ROOT = pathlib.Path(__file__).resolve().parent.parent

# The same examples in every run, on every worker: a property test that fails, fails
# again. (`@settings(...)` in a test module inherits from the profile loaded here.)
settings.register_profile("lumo", derandomize=True)
settings.load_profile("lumo")

# Test files that run in a process of their own (`tests/test_isolated.py`): their frozen
# passes through pointers record every BSDF alive, and in a worker that ran other tests
# first some are refused for derivative edges outside their `dr.isolate_grad` scope
# (issue 36: 2 of 8 full runs, 9 tests in a fresh clone with an empty HOME; the value
# holding the edges not yet found). Alone they pass.
ISOLATED = ["render/test_specialise.py"]
collect_ignore = [] if os.environ.get("LUMO_ISOLATED") else ISOLATED


@pytest.fixture(scope="session")
def root() -> pathlib.Path:
    return ROOT


@pytest.fixture(scope="session")
def phong_scene_path(root) -> pathlib.Path:
    return root / "scenes" / "phong_sphere.xml"


@pytest.fixture(scope="session", autouse=True)
def solver_cache(tmp_path_factory):
    """A cache of compiled solver steps (`lumo.fitting.solvers.cache_dir`) for this
    worker alone, new in every run: what a test finds there is what this worker wrote,
    not another worker's or another run's (nor the user's `~/.cache/lumo`). The
    processes the tests start inherit it."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("LUMO_CACHE_DIR", str(tmp_path_factory.getbasetemp() / "lumo-cache"))
        yield


def _float64() -> bool | None:
    """JAX's `jax_enable_x64` as a test finds it (its default where JAX is not loaded)."""
    jax = sys.modules.get("jax")
    if jax is None:
        return os.environ.get("JAX_ENABLE_X64", "").lower() in ("1", "true")
    return bool(jax.config.jax_enable_x64)


@pytest.fixture(autouse=True)
def jax_float64_unchanged():
    """A test leaves JAX's float64 setting as it found it: the tests after it on the
    same worker would otherwise run in another precision than they do alone."""
    before = _float64()
    yield
    assert _float64() == before, "this test changed jax_enable_x64 for the tests after it"
