"""The fitting room: fit definitions, parameters, targets, problems, solvers, results.

Modules:
    spec: a fit file (TOML) as one validated, frozen `FitSpec`, and its writer.
    suite: suites, one TOML file of many fits as cases over a base fit.
    params: the transforms between physical values and the solver's unconstrained `u`.
    photometric: photometric-stereo photographs as targets, and their lights.
    colour: an image's bit depth, transfer and primaries, decoded to linear Rec. 709.
    reference: targets rendered from another scene (a measured material).
    problem: one fit's scenes, renderer, targets, masks and packing.
    residuals: the residuals reduced to `P + 1` numbers, the host's sums, coarse steps.
    shards: one fit's targets across a Dask cluster (`Shard`, `Shards`, `ClusterSums`).
    texels: a bitmap's texels as fitted parameters, their sparse Jacobian.
    sparse: least squares with a sparse Jacobian (texels and a few globals).
    texture_fit: the problem of a fit with texture maps.
    bridge: the renderer as a JAX function (`jax_renderer`).
    solvers: the named methods, optimistix's least-squares solvers and Mitsuba's Adam.
    uncertainty: standard errors and correlations from the Jacobian at the solution.
    diagnosis: what a fit's status claims, checked against what its targets support.
    result: `FitResult`, what a fit found, how it ended and what it cost.
    run: `fit()`, a fit definition in, a `FitResult` out, the one driver.
    predict: a result rendered for another fit file's targets and scored (`predict`).

`bridge` and `solvers` are the only modules that import JAX. The room imports
`lumo.render` and below, never `lumo.batch`, `lumo.cli` or `lumo.studies`.
"""
