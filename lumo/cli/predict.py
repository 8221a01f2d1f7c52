"""`lumo predict RESULT.json FIT.toml -o DIR`: a fitted material rendered for the
targets of another fit file (held-out lights, views, exposures) and scored against them."""

from __future__ import annotations

import math

from lumo.cli.options import common, parse_sets


def add_parser(commands) -> None:
    p = commands.add_parser("predict", help="render a fit's result for held-out targets "
                                            "and score it")
    p.add_argument("result", help="a fit's result.json, or the folder holding it")
    p.add_argument("fit", help="a fit file whose targets are the held-out images (its "
                               "scene, [render] and parameters' keys and bounds)")
    p.add_argument("-o", "--output", help="folder for prediction.json and each target's "
                                          "render_<i>.exr and residual_<i>.exr")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a $name scene parameter for every target (over [scene.set])")
    common(p)
    p.set_defaults(run=run)


def lines(prediction) -> list[str]:
    """The closing text: the held-out error, the fit's beside it, the worst targets."""
    error = prediction.error
    out = [f"predicted {len(error.per_target)} targets of {prediction.fit} from "
           f"{prediction.result} in {prediction.seconds:.3g} s",
           f"{'':<10}{'RMSE':>12}{'relative':>12}",
           f"{'held out':<10}{error.rmse:>12.4g}{error.relative:>12.4g}"]
    fitted = prediction.fit_error
    if fitted:
        out.append(f"{'fit':<10}{fitted['rmse']:>12.4g}{fitted['relative']:>12.4g}")
    ranked = sorted((v, i) for i, v in enumerate(error.per_target_relative)
                    if not math.isnan(v))
    if len(ranked) > 1:
        worst = ", ".join(f"{i} ({v:.3g})" for v, i in ranked[::-1][:3])
        out.append(f"worst targets (relative RMSE): {worst}")
    if prediction.unused:
        out.append(f"not in the fit file, left out: {', '.join(prediction.unused)}")
    return out


def run(args) -> int:
    from lumo.fitting.predict import predict
    from lumo.render import backend

    backend.set_variant(args.variant)
    prediction = predict(args.result, args.fit, output=args.output,
                         scene_set=parse_sets(args.set))
    for line in lines(prediction):
        print(line)
    if args.output:
        print(f"wrote {args.output}/prediction.json and {len(prediction.error.per_target)} "
              f"renders and residuals")
    return 0
