"""The rendering room: Mitsuba and Dr.Jit, never JAX.

Modules:
    backend: the Mitsuba variant, and a check that its LLVM or CUDA backend works.
    scene: loading scenes with `$name` values, their keys and their film.
    analysis: what a scene and a fit need (`lumo inspect`), from the plugins' declarations.
    values: the fitted parameters' values in the scenes, as opaque Dr.Jit variables.
    arrays: aligned copies of NumPy data, thread scopes, calls of frozen functions.
    film: camera samples developed into images, with their tangents as channels.
    traces: `Traces`, the traces kept per seed and their memory, the ray tree's room.
    jacobians: `JacobianPasses`, the Jacobian's passes (fused, one by one, frozen).
    passes: the forward passes, the steps of Mitsuba's `ADIntegrator.render_forward`.
    renderer: `Renderer`, images and Jacobians at a parameter vector, of those parts.
    evaluator: `Sums` and `Evaluator`, what every evaluator of the residuals gives.
    sums: `ResidualSums`, a fit's `|r|^2`, `J^T r` and `J^T J` computed in Dr.Jit.

It imports `lumo.plugins` and `lumo.errors`, never `lumo.fitting` or anything above.
"""
