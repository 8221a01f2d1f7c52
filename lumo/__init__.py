"""lumo: fit the parameters of classic reflectance models to images.

    import lumo
    result = lumo.fit(lumo.load_spec("fits/phong_sphere.toml"))
    print(result.parameters["n"]["value"])

A fit built in Python is a `FitSpec` of its tables' dataclasses, `TargetSpec`,
`ParameterSpec`, `SolverSpec` and `RenderSpec` (`spec.replace(solver=lumo.SolverSpec(
max_steps=20), render=lumo.RenderSpec(spp=16))`), whose defaults are a fit file's.

Importing lumo activates a Mitsuba variant (`LUMO_VARIANT`, else `llvm_ad_rgb`) unless
one is already active, after checking that its backend works, and registers lumo's
plugins (`lumo_phong`, `lumo_cooktorrance`, `lumo_hall`, `lumo_blend`,
`lumo_whitted`) with it and with any variant set later. JAX is imported only by what
needs it (`fit`, `jax_renderer`).

Modules:
    fitting: fit files, parameters, targets, problems, solvers and results.
    render: scenes, images and Jacobians in Mitsuba and Dr.Jit.
    models: the reflectance models' maths, pure Dr.Jit functions.
    plugins: the Mitsuba plugins (installed from `plugins/`).
    batch: many fits in worker processes, resumable (`lumo batch`).
    studies: the stress matrix, the real-data report, error against time.
    cli: the `lumo` command.
    errors: the typed errors lumo raises for bad input.
    io: EXR images, JSON results and text files, written atomically.
"""

from lumo.errors import BackendError, ImageError, LumoError, SceneError, SpecError
from lumo.fitting.result import FitResult
from lumo.fitting.spec import (
    FitSpec,
    ParameterSpec,
    RenderSpec,
    SolverSpec,
    TargetSpec,
    load_spec,
    parse_spec,
)
from lumo.io import read_exr, write_exr, write_json
from lumo.render.backend import set_variant
from lumo.render.renderer import Renderer
from lumo.render.scene import load_scene

__all__ = [
    "BackendError",
    "FitResult",
    "FitSpec",
    "ImageError",
    "LumoError",
    "ParameterSpec",
    "RenderSpec",
    "Renderer",
    "SceneError",
    "SolverSpec",
    "SpecError",
    "TargetSpec",
    "fit",
    "jax_renderer",
    "load_scene",
    "load_spec",
    "parse_spec",
    "predict",
    "read_exr",
    "set_variant",
    "write_exr",
    "write_json",
]


def fit(spec, **kwargs):
    """Recover the parameters of a fit from its targets.

    Arguments:
        spec: a `FitSpec`, or the path of a fit file (TOML).
        method, max_steps: override `[solver] method` and `max_steps`.
        variant: the Mitsuba variant (default: the active one, else `LUMO_VARIANT`).
        on_step: called after every step with its history entry (for progress).
        scheduler: a Dask scheduler's address or a `distributed.Client`: the targets
            are sharded over its workers (`lumo.fitting.shards`).

    Returns:
        A `FitResult`; a fit that does not converge says so in its `status`.

    Raises:
        SpecError, SceneError, ImageError: bad input, named by file, field and value.
    """
    from lumo.fitting.run import fit as _fit

    return _fit(spec, **kwargs)


def predict(result, spec, **kwargs):
    """Render a fit's result for the targets of another fit (held-out lights, views,
    exposures) and score it, with the fit's own masking and normalisation.

    Arguments:
        result: a `FitResult`, or a `result.json` (its path or its folder).
        spec: the held-out fit: a `FitSpec` or a fit file's path; its targets are
            scored, its parameters take the result's fitted values.
        output: a folder for `prediction.json` and each target's render and residual.
        scene_set: `$name` values over the fit file's `[scene.set]`.

    Returns:
        A `lumo.fitting.predict.Prediction`: `error.rmse`, `error.relative` and
        `error.per_target`, beside the result's own `fit_error`.

    Raises:
        SpecError, SceneError, ImageError: bad input, named by file, field and value.
    """
    from lumo.fitting.predict import predict as _predict

    return _predict(result, spec, **kwargs)


def jax_renderer(renderer):
    """The renderer as a JAX function `render(x) -> images`.

    Arguments:
        renderer: a `lumo.Renderer`; `x` has shape `(renderer.size,)`, the images
            `(targets, height, width, channels)`.

    Returns:
        A function that works under `jax.jit`, `jax.grad`, `jax.jacfwd`, `jax.jacrev`
        and `jax.vmap`. Importing it turns on JAX's float64 (`jax_enable_x64`).
    """
    from lumo.fitting.bridge import jax_renderer as _jax_renderer

    return _jax_renderer(renderer)


def _activate() -> None:
    from lumo.render import backend

    try:
        backend.ensure_variant()
    except BackendError:
        # Importing must not fail on the environment: the same check runs again, and
        # raises with its message, when lumo first loads a scene or renders.
        pass


_activate()
