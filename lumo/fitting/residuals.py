"""A fit's residuals reduced to `P + 1` numbers with the full problem's loss, gradient
and Gauss-Newton matrix: what the solvers see of the images."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from lumo.render.arrays import isolated
from lumo.render.evaluator import Evaluator, Sums

# The fewest pixels a coarse fit's subset keeps (`coarse_stride`): a few parameters'
# worth of equations many times over, and far below the pixels of a large target.
COARSE_PIXELS = 16384


def coarse_stride(mask: np.ndarray) -> int | None:
    """The stride of a coarse fit's first steps on the kept pixels of `mask` `(targets,
    height, width, channels)`: the largest power of 2 whose every `stride`-th row and
    column keeps at least `COARSE_PIXELS` of them; None where even every second row
    and column keeps fewer (a coarse fit would not pay)."""
    kept = np.any(mask, axis=-1)
    stride = 1
    while int(kept[:, ::2 * stride, ::2 * stride].sum()) >= COARSE_PIXELS:
        stride *= 2
    return None if stride == 1 else stride


def strided(mask: np.ndarray, stride: int) -> np.ndarray:
    """The kept pixels of `mask` on every `stride`-th row and column."""
    coarse = np.zeros_like(mask)
    coarse[:, ::stride, ::stride] = mask[:, ::stride, ::stride]
    return coarse


class MaskedScale:
    """The residual's weight per pixel, `sqrt(w)` of its target where `mask` keeps the
    pixel and 0 elsewhere, made a target at a time when indexed: no float64 array of
    every target's pixels (300 MB at 12 targets of 1024x1024)."""

    def __init__(self, weights, mask: np.ndarray):
        self.weights = np.asarray(weights, dtype=np.float64)
        self.mask = mask

    def __len__(self) -> int:
        return len(self.mask)

    def __getitem__(self, i: int) -> np.ndarray:
        return np.where(self.mask[i], self.weights[i], 0.0)


class Residuals:
    """A fit's weighted residuals `sqrt(w) (render(x) - targets)` at the masked pixels,
    handed to the solver reduced to `P + 1` numbers.

    At each `x` the residual `r` (m entries) and its Jacobian `J` (m x P) become the
    `P + 1` numbers `(0, ..., 0, |r|)` and a `(P + 1) x P` matrix `[M; g^T / |r|]`, with
    `g = J^T r` and `M` the symmetric square root of `J^T J - g g^T / |r|^2` (positive
    semi-definite: `g^T (J^T J)^+ g` is the part of `|r|^2` in the columns of `J`). The
    loss `|r|^2`, the gradient `g` and the Gauss-Newton matrix `J^T J` are the full
    problem's, so a solver that uses only these (Gauss-Newton, Levenberg-Marquardt,
    dogleg, BFGS on the loss) takes the same steps, while its linear algebra and the
    data it moves no longer grow with the pixel count. The reduction is unique and
    moves continuously with `x`, and its residual changes between two points only by
    the change in `|r|`: the solver's test on successive residuals (`atol + rtol |r|`)
    is a test on the residual's norm, not on every pixel, where the float32 rounding
    of one bright pixel alone can exceed `atol`.

    Arguments:
        renderer: gives `residual_sums` (its `Evaluator` in Dr.Jit) where it can, and
            `render_with_jacobian(x)` (the host's sums, `HostSums`).
        targets: `(targets, height, width, channels)`; weights: `sqrt(w)` per target;
        mask: the residual's pixels, the targets' shape.
        hook: `hook(x, loss)` after each evaluation (the fit's history).
    """

    def __init__(self, renderer, targets, weights, mask, hook: Callable | None = None):
        self.renderer = renderer
        self.hook = hook
        self._kept: tuple[np.ndarray, Sums] | None = None
        targets = np.asarray(targets)  # as given (no copy): float64 where it is used
        scale = np.broadcast_to(np.asarray(weights, dtype=np.float64)[:, None, None, None],
                                targets.shape)
        self._data = (targets, scale, mask)
        # The sums in Dr.Jit where the renderer can (`lumo.render.sums.ResidualSums`): then
        # neither the images nor the Jacobian reach the host. Else the host's.
        sums = getattr(renderer, "residual_sums", None)
        source = None if sums is None else sums(targets, MaskedScale(weights, mask))
        self.source: Evaluator = HostSums(renderer, *self._data) if source is None else source
        # Whether the sums of a subset of the pixels cost less than all of them.
        self.selective = bool(getattr(source, "selective", False))

    def sums(self, x, keep: bool = False) -> Sums:
        """`(|r|^2, g, J^T J)` at `x`, and the hook told. `keep`: the next call, if at
        the same `x`, returns these again without evaluating or telling the hook (the
        solver's first evaluation where it goes on from a point already evaluated)."""
        x = np.asarray(x, dtype=np.float64)
        kept, self._kept = self._kept, None
        if kept is not None and np.array_equal(kept[0], x):
            return kept[1]
        try:
            sums = self.source.sums(x)
        except RuntimeError as exc:
            if isinstance(self.source, HostSums) or not isolated(exc):
                raise
            # A BSDF whose calls are isolated from what the scene derives from a fitted
            # value when it is updated (roughplastic's sampling weight from its diffuse
            # reflectance): the renderer's Jacobian, a pass per component, and the sums
            # on the host from then on.
            self.source = HostSums(self.renderer, *self._data)
            sums = self.source.sums(x)
        if self.hook is not None:
            self.hook(x, 0.5 * sums[0])
        if keep:
            self._kept = (x.copy(), sums)
        return sums

    def reduced(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The reduced residual `(P + 1,)` and Jacobian `(P + 1, P)` at `x`."""
        squares, g, gram = self.sums(x)
        p = g.shape[0]
        reduced = np.zeros(p + 1)
        reduced_jac = np.zeros((p + 1, p))
        if squares > 0:
            norm = np.sqrt(squares)
            reduced[p] = norm
            reduced_jac[p] = g / norm
            gram = gram - np.outer(g, g) / squares
        lam, V = np.linalg.eigh(gram)
        # Rounding can leave the smallest eigenvalues of a semi-definite matrix below 0.
        reduced_jac[:p] = np.einsum("ik,k,jk->ij", V, np.sqrt(np.maximum(lam, 0.0)), V)
        return reduced, reduced_jac


class HostSums:
    """The sums on the host (an `Evaluator`): `(|r|^2, J^T r, J^T J)` from the renderer's
    images and Jacobian at the masked pixels (`mask`), weighted by `scale` (the targets'
    shape)."""

    def __init__(self, renderer, targets: np.ndarray, scale: np.ndarray, mask):
        self.renderer = renderer
        self.index = np.flatnonzero(np.asarray(mask).reshape(-1))
        self.scale = scale.reshape(-1)[self.index]
        self.targets = self.scale * targets.reshape(-1)[self.index].astype(np.float64)

    def sums(self, x) -> Sums:
        images, jac = self.renderer.render_with_jacobian(x)
        p = jac.shape[-1]
        r = self.scale * images.reshape(-1).take(self.index) - self.targets
        # One row per parameter: the sums below run along rows.
        J = jac.reshape(-1, p).take(self.index, axis=0).T.astype(np.float64, order="C")
        J *= self.scale
        # No BLAS: its sums depend on its threads (a batch's workers run with fewer),
        # and a fit must land on the same bits wherever it runs; and in the solver's
        # callback thread its worker spins after each call (see
        # `lumo.fitting.run._one_blas_thread`).
        return Sums(float(np.sum(r * r)), np.einsum("ji,i->j", J, r),
                    np.einsum("ji,ki->jk", J, J))
