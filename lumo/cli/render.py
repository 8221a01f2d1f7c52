"""`lumo render SCENE.xml -o out.exr`: a scene rendered to an EXR file."""

from __future__ import annotations

import pathlib

from lumo.cli.options import at_least, common, parse_sets
from lumo.errors import SpecError


def add_parser(commands) -> None:
    p = commands.add_parser("render", help="render a scene to an EXR file")
    p.add_argument("scene", help="Mitsuba XML scene")
    p.add_argument("-o", "--output", required=True, help="output EXR file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="a $name scene parameter, or a mi.traverse key (with a dot)")
    p.add_argument("--spp", type=int, help="samples per pixel (default: the scene's)")
    p.add_argument("--seed", type=int, default=0)
    common(p)
    p.set_defaults(run=run)


def run(args) -> int:
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    from lumo import io
    from lumo.render import backend
    from lumo.render.scene import check_key, load_scene, outside_domain

    at_least(args.spp, 1, "--spp")
    if pathlib.Path(args.output).suffix.lower() != ".exr":
        raise SpecError(f"lumo render writes OpenEXR: name the file .exr, got "
                        f"{args.output!r}", field="--output")
    backend.set_variant(args.variant)
    values = parse_sets(args.set)
    xml_values = {k: v for k, v in values.items() if "." not in k}
    scene = load_scene(args.scene, xml_values)
    params = mi.traverse(scene)
    for key, value in values.items():
        if "." not in key:
            continue
        check_key(params, key, file=args.scene, field="--set")
        why = outside_domain(params, key, value)
        if why is not None:
            raise SpecError(f"{key}={value}: {why}", file=args.scene, field="--set")
        current = params[key]
        params[key] = type(current)(value) if not isinstance(value, list) else type(current)(*value)
    params.update()
    image = mi.render(scene, spp=args.spp or 0, seed=args.seed)
    dr.eval(image)
    image = np.asarray(image)
    path = io.write_exr(args.output, image)
    print(f"wrote {path} ({image.shape[1]}x{image.shape[0]}, {mi.variant()})")
    return 0
