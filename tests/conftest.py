import pathlib

import pytest

import lumo  # noqa: F401  (activates the variant and registers the plugins)

ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def root() -> pathlib.Path:
    return ROOT


@pytest.fixture(scope="session")
def phong_scene_path(root) -> pathlib.Path:
    return root / "scenes" / "phong_sphere.xml"
