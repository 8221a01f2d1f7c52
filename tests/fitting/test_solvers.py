"""The stepped solve (`lumo.fitting.solvers.solve_optimistix`) is optimistix's own: the
same steps, values and status as `optx.least_squares` / `optx.minimise` on a problem with
a known answer; and its compiled steps are kept in lumo's cache and rebuilt when the
cache is unreadable."""

import os
import subprocess
import sys

import numpy as np
import pytest

from lumo.fitting import solvers
from lumo.fitting.params import CODES

# Rosenbrock's valley as residuals of the physical values x = u (identity), with two
# components more: (10 (x1 - x0^2), 1 - x0, x2 - 0.5, 0).
U0 = np.array([-1.2, 1.0, 2.0])
CODES_ = np.array([CODES["identity"]] * 3)
LO, HI = np.zeros(3), np.ones(3)


def host(x):
    r = np.array([10 * (x[1] - x[0] ** 2), 1 - x[0], x[2] - 0.5, 0.0])
    J = np.array([[-20 * x[0], 10, 0], [-1, 0, 0], [0, 0, 1], [0, 0, 0.0]])
    return r, J


def optimistix_reference(method, max_steps):
    """optimistix's own loop on the problem, in float64 as lumo's steps run."""
    import jax

    with jax.enable_x64(True):
        return _optimistix_reference(method, max_steps)


def _optimistix_reference(method, max_steps):
    import jax.numpy as jnp
    import optimistix as optx

    def residuals(u, args):
        return jnp.stack([10 * (u[1] - u[0] ** 2), 1 - u[0], u[2] - 0.5, 0.0 * u[0]])

    solver = solvers._optimistix_solver(method, 1e-8, 1e-8)
    if method in solvers.MINIMISER_METHODS:
        def loss(u, args):
            r = residuals(u, args)
            return 0.5 * jnp.sum(r * r)

        sol = optx.minimise(loss, solver, jnp.asarray(U0), max_steps=max_steps, throw=False)
    else:
        sol = optx.least_squares(residuals, solver, jnp.asarray(U0), max_steps=max_steps,
                                 throw=False)
    return np.asarray(sol.value), int(sol.stats["num_steps"]), sol.result


@pytest.mark.parametrize("method", ["lm", "gn", "dogleg", "bfgs"])
@pytest.mark.parametrize("max_steps", [5, 200])
def test_the_stepped_solve_is_optimistix_loop(method, max_steps, tmp_path, monkeypatch):
    monkeypatch.setenv("LUMO_CACHE_DIR", str(tmp_path))
    solvers._steps.cache_clear()
    u, status, steps = solvers.solve_optimistix(U0, host, CODES_, LO, HI, method=method,
                                                max_steps=max_steps, rtol=1e-8, atol=1e-8)
    expected_u, expected_steps, result = optimistix_reference(method, max_steps)
    assert steps == expected_steps
    np.testing.assert_allclose(u, expected_u, rtol=1e-10, atol=1e-12)
    import optimistix as optx

    names = {int(np.asarray(item._value)): name
             for name, item in optx.RESULTS._name_to_item.items()}
    expected = names[int(np.asarray(result._value))]
    assert status == {"nonlinear_max_steps_reached": "max_steps_reached"}.get(expected,
                                                                               expected)
    if max_steps == 200 and method != "gn":
        assert status == "successful"
        np.testing.assert_allclose(u, [1.0, 1.0, 0.5], atol=1e-6)


def test_compiled_steps_are_kept_and_an_unreadable_cache_is_rebuilt(tmp_path, monkeypatch):
    monkeypatch.setenv("LUMO_CACHE_DIR", str(tmp_path))
    solvers._steps.cache_clear()
    solvers.prepare("lm", 1e-8, 1e-8, 3)
    (kept,) = (tmp_path / "solve").glob("solve-lm-3-*.bin")
    built = kept.read_bytes()
    # A new process loads what is kept: the same file, not written again.
    solvers._steps.cache_clear()
    stamp = kept.stat().st_mtime_ns
    solvers.prepare("lm", 1e-8, 1e-8, 3)
    assert kept.stat().st_mtime_ns == stamp
    # An unreadable file is built again, and the solve still works.
    kept.write_bytes(b"not a cache")
    solvers._steps.cache_clear()
    u, status, _ = solvers.solve_optimistix(U0, host, CODES_, LO, HI, method="lm",
                                            max_steps=200, rtol=1e-8, atol=1e-8)
    assert status == "successful"
    np.testing.assert_allclose(u, [1.0, 1.0, 0.5], atol=1e-6)
    # ... and kept again, loadable.
    assert kept.read_bytes() != b"not a cache" and len(kept.read_bytes()) > len(built) // 2
    solvers._steps.cache_clear()
    stamp = kept.stat().st_mtime_ns
    solvers.prepare("lm", 1e-8, 1e-8, 3)
    assert kept.stat().st_mtime_ns == stamp


def test_a_fit_leaves_jaxs_float64_setting_as_it_found_it(tmp_path, root):
    # In a process of its own: another test's import of lumo.bridge turns it on.
    code = ("import jax, lumo\n"
            f"result = lumo.fit({str(root / 'fits' / 'phong_sphere.toml')!r})\n"
            "assert result.status == 'successful', result.reason\n"
            "print(jax.config.jax_enable_x64)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "LUMO_CACHE_DIR": str(tmp_path)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "False"
