"""`lumo inspect SCENE.xml [FIT.toml]`: what the scene and the fit need."""

from __future__ import annotations

from lumo.cli.options import common, parse_sets


def add_parser(commands) -> None:
    p = commands.add_parser("inspect", help="what a scene (and a fit) needs")
    p.add_argument("scene", help="Mitsuba XML scene")
    p.add_argument("fit", nargs="?", help="fit file (TOML) whose parameters to show")
    p.add_argument("--set", action="append", metavar="NAME=VALUE", help="a $name scene parameter")
    common(p)
    p.set_defaults(run=run)


def run(args) -> int:
    import mitsuba as mi

    from lumo.fitting.spec import load_spec
    from lumo.render import backend
    from lumo.render.analysis import analyse
    from lumo.render.scene import check_key, declared_defaults, load_scene
    from lumo.render.values import own_keys, transform_of

    backend.set_variant(args.variant)
    keys: list[str] = []
    values = parse_sets(args.set)
    if args.fit:
        spec = load_spec(args.fit)
        keys = [p.key for p in spec.parameters]
        values = {**spec.scene_set, **values}
    scene = load_scene(args.scene, values)
    if args.fit:  # the keys a fit names, checked as `lumo fit` checks them
        params = mi.traverse(scene)
        for p in spec.parameters:
            if transform_of(params, p.key) is None:
                check_key(params, p.key, file=args.fit, field=f"{p.field}.key",
                          own=own_keys(scene, params))
    for line in analyse(scene, keys).lines():
        print(line)
    declared = declared_defaults(args.scene)
    if declared:  # what `[scene.set]`, a target's `set` and `--set` may give
        print("$ parameters: " + "; ".join(
            f"{name} = {values[name]} (set)" if name in values else f"{name} = {value}"
            for name, value in declared.items()))
    return 0
