import gc
import pathlib

import pytest

import lumo  # noqa: F401  (activates the variant and registers the plugins)

ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.fixture(autouse=True)
def _free_earlier_scenes():
    """Earlier tests' scenes freed before each test: a BSDF call through pointers traces
    every live BSDF, so a test's kernels would depend on what ran before it, and miss
    Dr.Jit's kernel cache."""
    gc.collect()


@pytest.fixture(scope="session")
def root() -> pathlib.Path:
    return ROOT


@pytest.fixture(scope="session")
def phong_scene_path(root) -> pathlib.Path:
    return root / "scenes" / "phong_sphere.xml"
