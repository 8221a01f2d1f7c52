"""`lumo fit [FIT.toml]`: one fit, with progress and a closing table."""

from __future__ import annotations

import pathlib

from lumo.cli.options import at_least, common
from lumo.fitting.spec import METHODS


def add_parser(commands) -> None:
    p = commands.add_parser("fit",
                            help="fit parameters to targets (default: fits/phong_sphere.toml)")
    p.add_argument("fit", nargs="?", help="fit file (TOML); default: the embedded phong_sphere")
    p.add_argument("-o", "--output", help="directory for result.json and the renders")
    p.add_argument("--method", choices=METHODS, help="override [solver] method")
    p.add_argument("--max-steps", type=int, help="override [solver] max_steps")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="shard the targets over the workers of this Dask scheduler")
    common(p)
    p.set_defaults(run=run)


def run(args) -> int:
    from rich.console import Console
    from rich.markup import escape
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from lumo.fitting.result import check_spec_output, solve_time
    from lumo.fitting.run import fit
    from lumo.fitting.spec import default_spec_path, load_spec
    from lumo.render import backend

    at_least(args.max_steps, 1, "--max-steps")
    backend.set_variant(args.variant)
    path = pathlib.Path(args.fit) if args.fit else default_spec_path()
    spec = load_spec(path)
    if args.output:  # refused before the fit, not after it, when its result would be lost
        check_spec_output(args.output, spec)
    # No markup in what it prints: reasons and labels hold brackets ("[render] spp",
    # "kd[r]"), which rich would take for tags and drop.
    console = Console(stderr=False, markup=False)
    method = args.method or spec.solver.method
    console.print(f"[bold]lumo fit[/bold] {escape(str(path))} ({method})", markup=True)
    max_steps = args.max_steps or spec.solver.max_steps
    columns = (TextColumn("{task.description}"), BarColumn(),
               TextColumn("step {task.completed}/{task.total}"),
               TextColumn("loss {task.fields[loss]:.3e}"), TimeElapsedColumn())
    with Progress(*columns, console=console, transient=True, disable=args.quiet) as progress:
        task = progress.add_task("fitting", total=max_steps, loss=float("nan"))

        def on_step(entry):
            progress.update(task, completed=entry["step"], loss=entry["loss"])

        result = fit(spec, method=args.method, max_steps=args.max_steps, on_step=on_step,
                     scheduler=args.scheduler)

    if not args.quiet:
        for line in result.analysis:
            console.print(line, style="dim", markup=False, highlight=False, soft_wrap=True)
    table = Table(title=f"{result.method}: {result.status} after {result.steps} steps, "
                        f"{result.renders} renders, {solve_time(result.to_json())}")
    for column in ("parameter", "truth", "start", "fitted", "std. error", "rel. error"):
        # Numbers wrap, never shortened with an ellipsis, on a narrow terminal.
        table.add_column(column, justify="right" if column != "parameter" else "left",
                         overflow="fold")
    errors = result.relative_errors()
    unidentifiable = set((result.uncertainty or {}).get("unidentifiable", []))

    def fmt(v, digits=6):
        if v is None:
            return "-"
        if isinstance(v, list):
            return "(" + ", ".join(f"{x:.{digits}g}" for x in v) + ")"
        return v if isinstance(v, str) else f"{v:.{digits}g}"

    for name, p in result.parameters.items():
        err = errors[name]
        se = p.get("standard_error")
        if p.get("map"):  # a texture map: its files, texels and the RMS error
            h, w, c = p["shape"]
            observed = "-" if p["observed"] is None else f"{p['observed']} of {h * w * c}"
            table.add_row(f"{name} ({w}x{h}x{c} map)", fmt(p["truth"]), fmt(p["init"]),
                          f"{p['value']}; texels observed: {observed}", fmt(se),
                          "-" if err is None else f"{err:.2e} RMS")
            continue
        if any(label == name or label.startswith(f"{name}[") for label in unidentifiable):
            se = "unidentifiable"
        elif se is not None and (result.uncertainty or {}).get("caveat"):
            se = "not meaningful"
        label = name if p.get("target") is None else f"{name} (target {p['target']})"
        table.add_row(label, fmt(p["truth"]), fmt(p["init"]), fmt(p["value"]),
                      se if isinstance(se, str) else fmt(se, 3),
                      "-" if err is None else f"{err:.2e}")
    console.print(table)
    if result.status != "successful" or (result.uncertainty is None and result.reason):
        # A successful fit whose analysis failed says so too.
        console.print(f"{result.status}: {result.reason}")
    strides = [entry["coarse"] for entry in result.history if "coarse" in entry]
    if strides:
        console.print(f"coarse: {len(strides)} of the {result.steps} steps on a pixel in "
                      f"{strides[0]} x {strides[0]}, the rest on every pixel")
    cluster = (result.settings or {}).get("cluster")
    if cluster:
        console.print(f"targets sharded over {len(cluster['shards'])} Dask workers: "
                      f"{cluster['shards']}")
        if cluster["lost"] is not None:
            console.print(f"a worker was lost at evaluation {cluster['lost']}; the fit went "
                          f"on in this process ({cluster['error']})")
    if unidentifiable:
        names = ", ".join(sorted(unidentifiable))
        console.print(f"the targets carry no information about: {names}")
    caveat = (result.uncertainty or {}).get("caveat")
    if caveat:
        console.print(f"standard errors not meaningful: {caveat}")
    if args.output:
        written = result.save(args.output)
        console.print(f"wrote {written}")
    return 0
