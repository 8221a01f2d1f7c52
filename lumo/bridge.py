"""The renderer as a JAX function: the one module that imports both JAX and Dr.Jit.

Dr.Jit's `dr.wrap` lets Dr.Jit call JAX, not JAX call Dr.Jit, so lumo builds the
other direction itself. If this looks like word soup, here is what is going on:

- `jax.pure_callback` runs `Renderer.render_with_jacobian` on the host and returns the
  images *and* their Jacobian `J` as primal outputs.
- A `jax.custom_jvp` defines the tangent as `J @ t`, written in `jnp`. That is linear
  in `t`, so JAX can transpose it: reverse mode (`jax.grad`, `jac="bwd"`, Dogleg,
  BFGS) works, not only forward mode. A JVP that called back into Dr.Jit on the
  tangents would not be transposable.
- The primal alone (no derivative asked for) renders without the Jacobian.
- `vmap_method="expand_dims"`: under `jax.vmap` the callback sees a leading batch axis
  (of size 1 for unbatched arguments) and renders each row.

The renderer caches the last point, so LM's repeated requests for the same Jacobian
cost nothing.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from lumo.problem import Renderer


def _batched(fn, x: np.ndarray, n_out: int):
    """Apply `fn` to each row of `x` (shape (..., P)); stack the outputs."""
    x = np.asarray(x)
    batch = x.shape[:-1]
    rows = x.reshape(-1, x.shape[-1])
    outs = [fn(row) for row in rows]
    return tuple(
        np.stack([o[k] for o in outs]).reshape(batch + outs[0][k].shape) for k in range(n_out)
    )


def jax_renderer(renderer: Renderer):
    """A JAX function from physical parameter values to the rendered images.

    Arguments:
        renderer: a `lumo.Renderer` (its scenes and keys fix what is rendered).

    Returns:
        `render(x) -> images`, `x` of shape `(P,)` (`P = renderer.size`), images of
        shape `(targets, height, width, channels)` in `x`'s dtype. It works under
        `jax.jit`, `jax.grad`, `jax.jacfwd`, `jax.jacrev` and `jax.vmap`.
    """
    shape = None

    def image_shape():
        nonlocal shape
        if shape is None:
            shape = renderer.render(renderer.current_values()).shape
        return shape

    def host_images(x):
        def one(row):
            return (renderer.render(row).astype(x.dtype),)

        return _batched(one, x, 1)[0]

    def host_images_and_jacobian(x):
        def one(row):
            images, jac = renderer.render_with_jacobian(row)
            return images.astype(x.dtype), jac.astype(x.dtype)

        return _batched(one, x, 2)

    def call_images(x):
        out = jax.ShapeDtypeStruct(image_shape(), x.dtype)
        return jax.pure_callback(host_images, out, x, vmap_method="expand_dims")

    def call_images_and_jacobian(x):
        out = (
            jax.ShapeDtypeStruct(image_shape(), x.dtype),
            jax.ShapeDtypeStruct(image_shape() + (renderer.size,), x.dtype),
        )
        return jax.pure_callback(host_images_and_jacobian, out, x, vmap_method="expand_dims")

    @jax.custom_jvp
    def render(x):
        return call_images(x)

    @render.defjvp
    def render_jvp(primals, tangents):
        (x,), (t,) = primals, tangents
        images, jac = call_images_and_jacobian(x)
        return images, jnp.tensordot(jac, t, axes=1)

    return render
