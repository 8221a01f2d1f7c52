"""The rendering room: Mitsuba and Dr.Jit, never JAX.

- `backend`: the Mitsuba variant, and a check that its LLVM or CUDA backend works.
- `scene`: loading scenes with `$name` values, their keys and their film.
- `analysis`: what a scene and a fit need (`lumo inspect`), from the plugins'
  declarations.
- `film`: camera samples developed into images, with their tangents as channels.
- `renderer`: `Renderer`, images and Jacobians at a parameter vector.
- `evaluator`: `Sums` and `Evaluator`, what every evaluator of a fit's residuals gives
  the solvers.
- `sums`: `ResidualSums`, a fit's `|r|^2`, `J^T r` and `J^T J` computed in Dr.Jit.

It imports `lumo.models`, `lumo.plugins` and the foundation (`lumo.errors`, `lumo.io`),
never `lumo.fitting` or anything above.
"""
