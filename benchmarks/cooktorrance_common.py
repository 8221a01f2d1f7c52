"""The shipped Cook-Torrance sphere scene with Mitsuba's own materials and integrators in
place of lumo's, for the benchmarks that compare the two on the same geometry and lights.

`scenes/cooktorrance_sphere.xml` is read and only two elements change: the `<bsdf
id="mat">` (so the key of its parameters stays `mat.*`) and the `<integrator>`. The
sensor, the sphere, the point light and every `$name` default stay as they are.
"""

from __future__ import annotations

import pathlib
import xml.etree.ElementTree as ET

import mitsuba as mi

ROOT = pathlib.Path(__file__).resolve().parent.parent
SPHERE_SCENE = ROOT / "scenes" / "cooktorrance_sphere.xml"
SPHERE_FIT = ROOT / "fits" / "cooktorrance_sphere.toml"

# The BSDF elements, in Mitsuba's XML. Their $name parameters are the shipped scene's.
BSDFS = {
    # Beckmann roughness is the RMS slope in lumo and Mitsuba alike (alpha = m).
    "roughplastic": """<bsdf type="roughplastic" id="mat">
        <string name="distribution" value="beckmann"/>
        <float name="alpha" value="$roughness"/>
        <float name="int_ior" value="$eta"/>
        <rgb name="diffuse_reflectance" value="$kd"/>
    </bsdf>""",
    # A rough mirror: Mitsuba's default conductor ("none") reflects everything.
    "roughconductor": """<bsdf type="roughconductor" id="mat">
        <string name="distribution" value="beckmann"/>
        <float name="alpha" value="$roughness"/>
    </bsdf>""",
}
INTEGRATORS = {
    "lumo_whitted": '<integrator type="lumo_whitted"/>',
    "direct": '<integrator type="direct"/>',
    "prb": '<integrator type="prb"><integer name="max_depth" value="2"/></integrator>',
}


def scene_xml(bsdf: str | None = None, integrator: str = "lumo_whitted") -> str:
    """The sphere scene's XML with the material `bsdf` (a key of BSDFS, or None for
    lumo_cooktorrance as shipped) and the integrator named."""
    tree = ET.parse(SPHERE_SCENE)
    scene = tree.getroot()
    for i, child in enumerate(list(scene)):
        if child.tag == "integrator":
            scene.remove(child)
            scene.insert(i, ET.fromstring(INTEGRATORS[integrator]))
        elif child.tag == "bsdf" and child.get("id") == "mat" and bsdf is not None:
            scene.remove(child)
            scene.insert(i, ET.fromstring(BSDFS[bsdf]))
    return ET.tostring(scene, encoding="unicode")


def load(bsdf: str | None = None, integrator: str = "lumo_whitted", **values) -> mi.Scene:
    """Load the sphere scene with `$name` values (e.g. light_angle=160, resolution=256)."""
    import lumo  # noqa: F401  (activates the variant and registers lumo's plugins)

    return mi.load_string(scene_xml(bsdf, integrator),
                          **{k: _xml_value(v) for k, v in values.items()})


def _xml_value(value) -> str:
    if isinstance(value, list | tuple):
        return ", ".join(str(v) for v in value)
    return str(value)
