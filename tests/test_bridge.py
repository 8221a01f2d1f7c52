"""The renderer as a JAX function: jit, grad, jacfwd, jacrev and vmap, against
central differences of the renderer itself."""

import jax
import numpy as np
import pytest

import lumo

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402


@pytest.fixture(scope="module")
def setup(phong_scene_path):
    scene = lumo.load_scene(phong_scene_path, {"resolution": 16})
    renderer = lumo.Renderer([scene], ["mat.ks", "mat.n"], spp=1)
    return renderer, lumo.jax_renderer(renderer)


X = np.array([0.4, 40.0])


def central_difference(renderer, x, i, h):
    xp, xm = x.copy(), x.copy()
    xp[i] += h
    xm[i] -= h
    return (renderer.render(xp).astype(np.float64) - renderer.render(xm)) / (2 * h)


def test_primal_and_jit_agree_with_the_renderer(setup):
    renderer, render = setup
    expected = renderer.render(X)
    np.testing.assert_array_equal(np.asarray(render(jnp.asarray(X))), expected)
    np.testing.assert_array_equal(np.asarray(jax.jit(render)(jnp.asarray(X))), expected)


@pytest.mark.parametrize("transform", [jax.jacfwd, jax.jacrev])
def test_jacobian_matches_central_differences(setup, transform):
    renderer, render = setup
    jac = np.asarray(jax.jit(transform(render))(jnp.asarray(X)))
    assert jac.shape == renderer.render(X).shape + (2,)
    for i, h in enumerate([1e-3, 0.05]):
        fd = central_difference(renderer, X, i, h)
        err = np.abs(jac[..., i] - fd).max() / np.abs(fd).max()
        assert err < 1e-2


def test_grad_of_a_user_loss(setup):
    renderer, render = setup
    target = jnp.asarray(renderer.render(np.array([0.5, 30.0])))

    def loss(x):
        return 0.5 * jnp.sum((render(x) - target) ** 2)

    g = np.asarray(jax.grad(loss)(jnp.asarray(X)))
    for i, h in enumerate([1e-3, 0.05]):
        xp, xm = X.copy(), X.copy()
        xp[i] += h
        xm[i] -= h
        fd = (float(loss(jnp.asarray(xp))) - float(loss(jnp.asarray(xm)))) / (2 * h)
        assert g[i] == pytest.approx(fd, rel=1e-2)


def test_vmap_renders_each_row(setup):
    renderer, render = setup
    xs = np.array([[0.4, 40.0], [0.1, 5.0], [0.9, 300.0]])
    batch = np.asarray(jax.vmap(render)(jnp.asarray(xs)))
    for row, image in zip(xs, batch, strict=True):
        np.testing.assert_array_equal(image, renderer.render(row))
    jac = np.asarray(jax.vmap(jax.jacfwd(render))(jnp.asarray(xs)))
    assert jac.shape == (3,) + renderer.render(X).shape + (2,)
    np.testing.assert_allclose(jac[1], renderer.render_with_jacobian(xs[1])[1], rtol=1e-6)
