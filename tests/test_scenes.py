"""The shipped scenes and fits need nothing beside `scenes/` and `fits/`: they run from
a fresh clone and from the installed wheel (which holds those two folders alone).

Each test works on a copy of the two folders in a temporary folder, where `../shared`
(the project's shared data, beside the checkout) is not there to be found.

test01  every file a scene names lies inside the copy and is there, and every scene loads
test02  every fit (each case of a suite) names its scene, images, masks and reference
        scenes inside the copy, and its scenes load with the values it gives them
test03  a scene that names a file under ../shared fails test01's check

The real data is the exception: photographs and measured tables that no code can make,
read from ../shared/data (`lumo real`, lumo.studies.real.data). Its fits and the scene
of its measured materials are left out, and must name nothing else outside.
"""

from __future__ import annotations

import pathlib
import re
import shutil
import xml.etree.ElementTree as ET

import pytest

import lumo
from lumo.fitting.suite import load_cases
from lumo.studies.real.data import FITS as REAL_FITS

REAL_DATA = frozenset({*REAL_FITS, "photometric_measured.xml"})
_VALUE = re.compile(r"\$(\w+)")


@pytest.fixture
def copy(root, tmp_path):
    """`scenes/` and `fits/` copied side by side into an empty folder, which is also the
    working directory (Mitsuba looks for a file there too)."""
    checkout = tmp_path / "checkout"
    for folder in ("scenes", "fits"):
        shutil.copytree(root / folder, checkout / folder,
                        ignore=shutil.ignore_patterns("__pycache__"))
    assert not (tmp_path / "shared").exists()
    return checkout


def _named_files(scene: pathlib.Path, values: dict | None = None) -> list[pathlib.Path]:
    """The files a scene names (every `filename` property and `<include>`), with its
    `$name` defaults and `values` put in, resolved against its folder as Mitsuba does."""
    root = ET.parse(scene).getroot()
    known = {d.get("name"): d.get("value") for d in root.iter("default")}
    known.update({k: str(v) for k, v in (values or {}).items()})
    names = [e.get("value") for e in root.iter() if e.get("name") == "filename"]
    names += [e.get("filename") for e in root.iter("include")]
    return [(scene.parent / _VALUE.sub(lambda m: known[m.group(1)], name)).resolve()
            for name in names]


def _outside(files, copy: pathlib.Path) -> list[str]:
    """What is wrong with `files`: each one outside `copy` or absent, as a message."""
    return ([f"{f} lies outside the copy" for f in files if not f.is_relative_to(copy)]
            + [f"{f} is absent" for f in files if f.is_relative_to(copy) and not f.is_file()])


def _scenes(copy):
    return sorted(p for p in (copy / "scenes").glob("*.xml") if p.name not in REAL_DATA)


def _frozen(values: dict) -> tuple:
    """`values` as sorted (name, value) pairs, a colour's list made a tuple."""
    return tuple(sorted((k, tuple(v) if isinstance(v, list) else v) for k, v in values.items()))


def _fit(path: pathlib.Path):
    """The files a fit file names, directly or through its scenes (resolved), and the
    scenes it loads with their values: ({files}, {(scene, values)})."""
    files, scenes = set(), set()
    # load_cases: lumo.load_spec for a file that is one fit, and each case of a suite.
    for case in load_cases(path):
        spec = case.spec
        for t in spec.targets:
            scenes.add((spec.scene, _frozen({**spec.scene_set, **t.set})))
            if t.reference:
                scenes.add((t.reference, _frozen(t.reference_set)))
            files |= {t.image, t.mask} - {None}
    files = {pathlib.Path(f).resolve() for f in files | {scene for scene, _ in scenes}}
    for scene, values in scenes:
        files |= set(_named_files(pathlib.Path(scene), dict(values)))
    return files, scenes


def test01_every_scene_loads_from_the_copy(copy, monkeypatch):
    monkeypatch.chdir(copy.parent)
    scenes = _scenes(copy)
    assert {"cooktorrance_teapot.xml", "hall_mesh.xml", "hall_slab.xml"} <= \
        {p.name for p in scenes}
    for scene in scenes:
        assert not _outside(_named_files(scene), copy.resolve()), scene.name
        meshes = [s for s in lumo.load_scene(scene).shapes() if s.is_mesh()]
        # A mesh of lumo's own (not Mitsuba's cube) carries texture coordinates.
        assert all(m.has_vertex_texcoords() for m in meshes
                   if m.class_name() == "PLYMesh"), scene.name


def test02_every_fit_loads_from_the_copy(copy, monkeypatch):
    monkeypatch.chdir(copy.parent)
    fits = sorted(p for p in (copy / "fits").glob("*.toml") if p.name not in REAL_DATA)
    assert {"cooktorrance_teapot.toml", "hall_mesh_eta.toml"} <= {p.name for p in fits}
    loaded = set()
    for fit in fits:
        files, scenes = _fit(fit)
        assert not _outside(files, copy.resolve()), fit.name
        for scene, values in scenes - loaded:
            lumo.load_scene(scene, dict(values))
        loaded |= scenes


def test02_the_real_data_is_the_only_exception(copy):
    # What the tests above leave out needs the real data, and nothing else outside.
    shared_data = copy.parent.resolve() / "shared" / "data"
    for name in sorted(REAL_DATA):
        path = copy / ("scenes" if name.endswith(".xml") else "fits") / name
        files = _named_files(path) if name.endswith(".xml") else _fit(path)[0]
        outside = [f for f in files if not f.is_relative_to(copy.resolve())]
        assert outside, f"{name} needs no real data: test it with the others"
        assert all(f.is_relative_to(shared_data) for f in outside), (name, outside)
        assert not [f for f in files if f.is_relative_to(copy.resolve()) and not f.is_file()]


def test03_a_file_under_shared_fails_the_check(copy):
    source = (copy / "scenes" / "cooktorrance_teapot.xml").read_text()
    bad = copy / "scenes" / "bad.xml"
    bad.write_text(source.replace('value="meshes/teapot.ply"',
                                  'value="../../shared/data/meshes/teapot.ply"'))
    problems = _outside(_named_files(bad), copy.resolve())
    assert len(problems) == 1 and "teapot.ply lies outside the copy" in problems[0]
    with pytest.raises(lumo.SceneError, match="teapot.ply"):
        lumo.load_scene(bad)
