"""The fitting room: fit definitions, parameters, targets, solvers, results.

- `spec`, `suite`: a fit file (TOML) as one validated, frozen `FitSpec`; suites of them.
- `params`: the transforms between physical values and the solver's unconstrained `u`.
- `targets`, `photometric`, `reference`: the target images (synthetic, EXR,
  photographs, other scenes' renders) and their masks.
- `problem`: one fit's scenes, renderer, targets and residuals.
- `bridge`, `solvers`: the renderer as a JAX function and the named methods; the only
  modules that import JAX.
- `uncertainty`, `diagnosis`, `result`: standard errors, the status's checks, the result.
- `run`: `fit()`, a fit definition in, a `FitResult` out.

It imports `lumo.render` and below, never `lumo.batch`, `lumo.cli` or `lumo.studies`.
"""
