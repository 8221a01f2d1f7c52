"""The renderer as a JAX function: jit, grad, jacfwd, jacrev and vmap, against
central differences of the renderer itself."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lumo


@pytest.fixture(scope="module", autouse=True)
def float64():
    """JAX's float64 for this module's tests, as `lumo.jax_renderer` documents (importing
    the bridge turns it on), and the worker's setting back after them: the tests that
    follow on the same worker see JAX's default, as they do alone."""
    before = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", True)
    yield
    jax.config.update("jax_enable_x64", before)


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


def test_reverse_mode_is_forward_modes_transpose(setup):
    """Central differences of float32 renders bound the Jacobian to about 1% (above);
    reverse mode is held to more: both modes transform the same Jacobian `J` (float32,
    cast to float64), forward as `J t`, reverse as its transpose `J^T c`, so with unit
    `t` and `c` each entry is one product `J_ij * 1`, and the two agree to float64
    rounding (1e-12 leaves room for a summation order)."""
    _, render = setup
    x = jnp.asarray(X)
    forward = np.asarray(jax.jit(jax.jacfwd(render))(x))
    reverse = np.asarray(jax.jit(jax.jacrev(render))(x))
    np.testing.assert_allclose(reverse, forward, rtol=1e-12, atol=1e-12 * np.abs(forward).max())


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


class _Linear:
    """A renderer whose image is `image + J (x - x0)` (one target, 4 x 5 pixels)."""

    def __init__(self, jac, image):
        self.jac, self.image = jac, image

    def render_with_jacobian(self, x):
        return self.image + self.jac @ np.asarray(x), self.jac


@pytest.mark.parametrize("case", ["full rank", "a zero column", "zero residual"])
def test_reduced_residuals_keep_the_loss_gradient_and_gauss_newton_matrix(case):
    from lumo.fitting.residuals import Residuals

    rng = np.random.default_rng(3)
    jac = rng.normal(size=(1, 4, 5, 3, 3)).astype(np.float32)
    if case == "a zero column":
        jac[..., 1] = 0.0
    targets = rng.normal(size=(1, 4, 5, 3)).astype(np.float32)
    image = targets.copy() if case == "zero residual" else np.zeros_like(targets)
    mask = rng.random(targets.shape) > 0.3
    weight = np.array([0.7])
    x = np.zeros(3)
    r_red, j_red = Residuals(_Linear(jac, image), targets, weight, mask).reduced(x)
    # The full problem in float64: the masked, weighted residual and Jacobian.
    r = (weight[0] * (image.astype(np.float64) - targets))[mask]
    J = weight[0] * jac.astype(np.float64)[mask]
    assert r_red.shape == (4,) and j_red.shape == (4, 3)
    np.testing.assert_allclose(r_red @ r_red, r @ r, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(j_red.T @ r_red, J.T @ r, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(j_red.T @ j_red, J.T @ J, rtol=1e-10, atol=1e-10)
    # All of the residual is in its last entry, so successive residuals differ by |r|.
    np.testing.assert_array_equal(r_red[:3], 0.0)


def test_a_fit_through_reduced_residuals_lands_where_the_full_ones_do(root):
    """optimistix's LM on the full residuals (through `lumo.jax_renderer`) and `lumo.fit`
    (reduced residuals) recover the same values of the default fit."""
    import optimistix as optx

    from lumo.fitting.problem import Problem
    from lumo.fitting.solvers import _optimistix_solver, physical

    spec = lumo.load_spec(root / "fits" / "phong_sphere.toml")
    result = lumo.fit(spec)
    problem = Problem(spec)
    render = lumo.jax_renderer(problem.renderer)
    codes, lo, hi = (jnp.asarray(a) for a in problem.packing.arrays())
    targets, mask = jnp.asarray(problem.targets), jnp.asarray(problem.masks)

    def residuals(u, _):
        return jnp.where(mask, render(physical(u, codes, lo, hi)) - targets, 0.0).reshape(-1)

    u0 = jnp.asarray(problem.packing.to_unconstrained(problem.x_init))
    solver = _optimistix_solver("lm", spec.solver.rtol, spec.solver.atol)
    sol = optx.least_squares(residuals, solver, u0, max_steps=spec.solver.max_steps)
    x = np.asarray(physical(sol.value, codes, lo, hi))
    fitted = np.array([result.parameters[p.name]["value"] for p in spec.parameters])
    np.testing.assert_allclose(fitted, x, rtol=1e-6)
    np.testing.assert_allclose(fitted, problem.x_truth, rtol=1e-6)


def test_a_wrong_length_input_is_a_clear_error(setup):
    """Through `jax_renderer` as through `Renderer.render`: one line naming the length."""
    renderer, render = setup
    with pytest.raises(ValueError, match=rf"expected {renderer.size} parameter values, "
                                         r"got shape \(1,\)"):
        render(jnp.zeros(1))
    with pytest.raises(ValueError, match=rf"expected {renderer.size} parameter values"):
        jax.jit(render)(jnp.zeros(renderer.size + 1))
