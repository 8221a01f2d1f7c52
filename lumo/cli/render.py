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
    from lumo.render.scene import check_key, check_samples, load_scene, outside_domain

    at_least(args.spp, 1, "--spp")
    if pathlib.Path(args.output).suffix.lower() != ".exr":
        raise SpecError(f"lumo render writes OpenEXR: name the file .exr, got "
                        f"{args.output!r}", field="--output")
    backend.set_variant(args.variant)
    values = parse_sets(args.set)
    xml_values = {k: v for k, v in values.items() if "." not in k}
    scene = load_scene(args.scene, xml_values)
    check_samples(scene, args.spp, file=args.scene, field="--spp")
    params = mi.traverse(scene)
    for key, value in values.items():
        if "." not in key:
            continue
        check_key(params, key, file=args.scene, field="--set")
        current = params[key]
        numbers = list(value) if isinstance(value, list | tuple) else [value]
        if not numbers or not all(isinstance(v, int | float) and not isinstance(v, bool)
                                  for v in numbers):
            raise SpecError(f"{key}={value!r}: expected a number, or numbers separated by "
                            f"commas (the parameter is a {type(current).__name__})",
                            file=args.scene, field="--set")
        why = outside_domain(params, key, value)
        if why is not None:
            raise SpecError(f"{key}={value}: {why}", file=args.scene, field="--set")
        # A number per entry of a Float (one, for a BSDF's property), one or a number
        # per component of a Color3f or Point3f.
        size = dr.size_v(type(current))
        counts = {dr.width(current)} if size == dr.Dynamic else {1, size}
        if len(numbers) not in counts:
            raise SpecError(f"{key}={','.join(f'{v:g}' for v in numbers)}: its "
                            f"{type(current).__name__} takes "
                            f"{' or '.join(map(str, sorted(counts)))} number(s), not "
                            f"{len(numbers)}", file=args.scene, field="--set")
        params[key] = type(current)(*numbers)
    params.update()
    rendered = mi.render(scene, spp=args.spp or 0, seed=args.seed)
    dr.eval(rendered)
    image = np.asarray(rendered)
    path = io.write_exr(args.output, image)
    print(f"wrote {path} ({image.shape[1]}x{image.shape[0]}, {mi.variant()})")
    return 0
