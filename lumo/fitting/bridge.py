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
- Renderers are looked up by an integer id that travels as an ordinary (traced)
  argument, and the image shape is static: so one compiled JAX function serves every
  renderer of the same shape.

The renderer caches the last point, so repeated requests for the same Jacobian cost
nothing. Importing this module enables float64 in JAX (`jax_enable_x64`); the images
stay float32 in Dr.Jit. A fit does not use this module: its solver steps see the host's
residuals as arguments (`lumo.fitting.solvers`).
"""

from __future__ import annotations

import functools
import itertools
import weakref

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from lumo.render.renderer import Renderer  # noqa: E402

_REGISTRY: dict[int, Renderer] = {}  # id -> a renderer
_ids = itertools.count()


def register(renderer) -> int:
    """Make a `Renderer` callable from JAX by id."""
    rid = next(_ids)
    _REGISTRY[rid] = renderer
    return rid


def unregister(rid: int) -> None:
    _REGISTRY.pop(rid, None)


def _rows(x: np.ndarray, rid: np.ndarray):
    x = np.asarray(x)
    rid = np.broadcast_to(np.asarray(rid), x.shape[:-1])
    return x.shape[:-1], x.reshape(-1, x.shape[-1]), rid.reshape(-1)


def _host_images(x, rid):
    batch, rows, ids = _rows(x, rid)
    out = [_REGISTRY[int(i)].render(row) for row, i in zip(rows, ids, strict=True)]
    return np.stack(out).reshape(batch + out[0].shape).astype(x.dtype)


def _host_images_and_jacobian(x, rid):
    batch, rows, ids = _rows(x, rid)
    images, jacobians = [], []
    for row, i in zip(rows, ids, strict=True):
        image, jac = _REGISTRY[int(i)].render_with_jacobian(row)
        images.append(image)
        jacobians.append(jac)
    return (np.stack(images).reshape(batch + images[0].shape).astype(x.dtype),
            np.stack(jacobians).reshape(batch + jacobians[0].shape).astype(x.dtype))


@functools.partial(jax.custom_jvp, nondiff_argnums=(2,))
def render_by_id(x, rid, shape: tuple[int, ...]):
    """The images `shape` of the registered renderer `rid` at physical values `x`."""
    out = jax.ShapeDtypeStruct(shape, x.dtype)
    return jax.pure_callback(_host_images, out, x, rid, vmap_method="expand_dims")


@render_by_id.defjvp
def _render_by_id_jvp(shape, primals, tangents):
    x, rid = primals
    t, _ = tangents
    out = (jax.ShapeDtypeStruct(shape, x.dtype),
           jax.ShapeDtypeStruct(shape + (x.shape[-1],), x.dtype))
    images, jac = jax.pure_callback(_host_images_and_jacobian, out, x, rid,
                                    vmap_method="expand_dims")
    return images, jnp.tensordot(jac, t, axes=1)


def jax_renderer(renderer: Renderer):
    """A JAX function from physical parameter values to the rendered images.

    Arguments:
        renderer: a `lumo.Renderer` (its scenes and keys fix what is rendered).

    Returns:
        `render(x) -> images`, `x` of shape `(P,)` (`P = renderer.size`), images of
        shape `(targets, height, width, channels)` in `x`'s dtype. It works under
        `jax.jit`, `jax.grad`, `jax.jacfwd`, `jax.jacrev` and `jax.vmap`.
    """
    shape = tuple(renderer.render(renderer.values.current()).shape)
    rid = register(renderer)

    def render(x):
        if jnp.shape(x) != (renderer.size,):  # as `Renderer.render` says it
            raise ValueError(f"expected {renderer.size} parameter values, got shape "
                             f"{jnp.shape(x)}")
        return render_by_id(x, jnp.asarray(rid, dtype=jnp.int32), shape)

    weakref.finalize(render, unregister, rid)
    return render
