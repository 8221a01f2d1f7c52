"""Least squares with a sparse Jacobian: texel maps and a few global parameters.

The residuals' Jacobian in texels is sparse (a pixel sees the few texels its camera
samples read); global parameters (an exponent `n`, an `eta`) touch every pixel. The
Jacobian is held as both parts, `J = [T G]`: `T` a `scipy.sparse` matrix of the
texels' columns, `G` a dense matrix of the globals'. Its normal matrix is arrow-shaped,
as in bundle adjustment: `T^T T` block-sparse, `G^T G` small and dense, `T^T G` a
border.

- `Normal`: the normal matrix in its arrow's parts, `T^T T` sparse (a texel couples
  with the texels its pixels' samples also read), `T^T G` and `G^T G` dense.
- `solve_normal`: `(J^T J + diag(d)) x = b` by the Schur complement on the globals;
  the texel block factorised (SciPy's SuperLU) up to `DIRECT_LIMIT` unknowns, else by
  conjugate gradients (SciPy's `cg`) preconditioned by the inverse of its diagonal
  blocks: one per texel (its channels in every map of its size, `Groups`).
- `levenberg_marquardt`: Madsen, Nielsen and Tingleff's Levenberg-Marquardt (their
  damping update, Marquardt's scaling by the normal matrix's diagonal, held from
  below) with steps
  projected onto the bounds, its linear systems solved by `solve_normal`. optimistix's
  solvers take JAX functions and factor dense matrices; this Jacobian is a host sparse
  matrix, so the step is written here.
- `covariance`: per texel, its marginal variance (a dense inverse, for a few thousand
  texels) or the inverse of its block (its variance with its neighbours held), and
  their ratio, its variance inflation factor; for the globals, the inverse of the
  Schur complement `G^T G - G^T T (T^T T)^-1 T^T G` (every texel marginalised).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from lumo.render.evaluator import Sums


@dataclasses.dataclass(frozen=True)
class Linearised:
    """The residuals `r` (m,) at a point and their Jacobian `[texels globals]`:
    `texels` (m, t) sparse, `globals` (m, g) dense."""

    r: np.ndarray
    texels: sp.csr_matrix
    globals: np.ndarray

    @property
    def sizes(self) -> tuple[int, int]:
        return self.texels.shape[1], self.globals.shape[1]

    def matvec(self, v: np.ndarray) -> np.ndarray:
        t = self.sizes[0]
        return self.texels @ v[:t] + self.globals @ v[t:]

    def rmatvec(self, w: np.ndarray) -> np.ndarray:
        return np.concatenate([self.texels.T @ w, self.globals.T @ w])

    def sums(self) -> Sums:
        """Its sums (`lumo.render.evaluator.Sums`), the normal matrix in its arrow's
        parts (`Normal`)."""
        return Sums(float(self.r @ self.r), self.rmatvec(self.r), Normal.of(self))

    def diagonal(self) -> np.ndarray:
        """The normal matrix's diagonal: each column's sum of squares."""
        texels = np.asarray(self.texels.multiply(self.texels).sum(axis=0)).reshape(-1)
        return np.concatenate([texels, np.sum(self.globals ** 2, axis=0)])


@dataclasses.dataclass(frozen=True)
class Groups:
    """The texel columns that form one block of the normal matrix's diagonal: each
    row of each array is one texel's columns (its channels in every map of one size)."""

    blocks: tuple[np.ndarray, ...]

    @classmethod
    def diagonal(cls, size: int) -> Groups:
        return cls((np.arange(size)[:, None],))


@dataclasses.dataclass(frozen=True)
class Normal:
    """The normal matrix `J^T J` of a `Linearised`, in its arrow's parts: `tt = T^T T`
    (sparse, symmetric), `tg = T^T G` (dense), `gg = G^T G` (dense)."""

    tt: sp.csr_matrix
    tg: np.ndarray
    gg: np.ndarray

    @classmethod
    def of(cls, J: Linearised) -> Normal:
        transpose = J.texels.T.tocsr()
        return cls((transpose @ J.texels).tocsr(), transpose @ J.globals,
                   J.globals.T @ J.globals)

    def diagonal(self) -> np.ndarray:
        return np.concatenate([self.tt.diagonal(), np.diag(self.gg)])

    def blocks(self, groups: Groups) -> list[np.ndarray]:
        """The diagonal blocks `(n, s, s)` of each group."""
        out = []
        for block in groups.blocks:
            n, s = block.shape
            entries = np.zeros((n, s, s))
            for a in range(s):
                for b in range(a, s):
                    entries[:, a, b] = entries[:, b, a] = np.asarray(
                        self.tt[block[:, a], block[:, b]]).reshape(-1)
            out.append(entries)
        return out


def _inverse_blocks(blocks: np.ndarray, rcond: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """Each symmetric block's pseudo-inverse, from its eigenvalues above `rcond` times
    its largest, and whether it had none below (the texel is determined). A texel's
    channel that no pixel sees has a zero row and column: it stays zero, and does not
    count against the rest."""
    values, vectors = np.linalg.eigh(blocks)
    top = np.max(values, axis=1, keepdims=True)
    kept = values > rcond * np.maximum(top, 1e-300)
    inverse = np.einsum("nij,nj,nkj->nik", vectors, np.where(kept, 1.0 / np.where(
        kept, values, 1.0), 0.0), vectors)
    seen = np.einsum("nii->ni", blocks) > 0
    return inverse, kept.sum(axis=1) >= seen.sum(axis=1)


@dataclasses.dataclass
class Solve:
    """A linear solve: `direct` (a sparse factorisation) or conjugate gradients (its
    iterations), and whether it met its tolerance."""

    direct: bool = False
    iterations: int = 0
    converged: bool = True


# Up to this many free texel entries, the texel block is factorised (SuperLU, SciPy's,
# with its minimum-degree ordering of A + A^T); above, it is solved by block-
# preconditioned conjugate gradients. Measured on benchmarks/textures.py's plane (a
# well-conditioned block): 16 385 unknowns, a fit in 11.7 s factorised, 1.1 s by CG.
# The ill-conditioned blocks of small maps (a sphere's silhouette) favour the factor.
DIRECT_LIMIT = 5_000
PERMC = "MMD_AT_PLUS_A"
# The damping's start, relative to the normal matrix's diagonal. Measured on the plane
# at 128^2 texels: steps to an RMS error of 1e-3 are 7 from 1e-3 (Madsen, Nielsen and
# Tingleff's value for a start far from the solution), 3 from 1e-5 and from 1e-7; the
# texels enter the residuals linearly, and a refused step raises it.
LAMBDA0 = 1e-5
MIN_SCALING = 1e-3


class _TexelSolver:
    """Solves with the texel block `A = T^T T + diag(d)` over the free texel entries:
    factorised, or by conjugate gradients preconditioned by its diagonal blocks."""

    def __init__(self, normal: Normal, damping: np.ndarray, free: np.ndarray, groups: Groups,
                 *, rtol: float, maxiter: int, direct_limit: int):
        t = normal.tt.shape[0]
        self.index = np.flatnonzero(free[:t])
        A = normal.tt[self.index][:, self.index] + sp.diags(damping[:t][self.index])
        self.A, self.rtol, self.maxiter = A.tocsr(), rtol, maxiter
        self.record = Solve(direct=len(self.index) <= direct_limit)
        self.t = t
        if self.record.direct:
            self.factor = spla.splu(A.tocsc(), permc_spec=PERMC)
            return
        # The preconditioner: each texel's damped block inverted (over its free entries).
        position = np.full(t, -1)
        position[self.index] = np.arange(len(self.index))
        self.parts = []
        for group, entries in zip(groups.blocks, normal.blocks(groups), strict=True):
            keep = free[:t][group]
            damped = entries + np.einsum("ni,ij->nij", damping[group], np.eye(group.shape[1]))
            damped = damped * (keep[:, :, None] & keep[:, None, :])
            self.parts.append((np.where(keep, position[group], 0), keep,
                               _inverse_blocks(damped)[0]))

    def _precondition(self, v):
        out = np.zeros_like(v)
        for where, keep, inverse in self.parts:
            block = np.einsum("nij,nj->ni", inverse, v[where] * keep)
            np.add.at(out, where[keep], block[keep])
        return out

    def solve(self, b: np.ndarray) -> np.ndarray:
        """`A^-1 b`, `b` over every texel entry (the non-free ignored); the result 0 off
        the free entries."""
        out = np.zeros((self.t,) + b.shape[1:])
        rhs = b[self.index]
        if self.record.direct:
            out[self.index] = self.factor.solve(rhs)
            return out
        size = len(self.index)
        M = spla.LinearOperator((size, size), matvec=self._precondition, dtype=np.float64)
        columns = rhs.reshape(size, -1)
        solved = np.zeros_like(columns)
        for k in range(columns.shape[1]):
            def count(_):
                self.record.iterations += 1

            solved[:, k], info = spla.cg(self.A, columns[:, k], rtol=self.rtol, atol=0.0,
                                         maxiter=self.maxiter, M=M, callback=count)
            self.record.converged &= info == 0
        out[self.index] = solved.reshape(rhs.shape)
        return out


def solve_normal(normal: Normal, b: np.ndarray, damping: np.ndarray, free: np.ndarray,
                 groups: Groups, *, rtol: float = 1e-6, maxiter: int = 500,
                 direct_limit: int | None = None) -> tuple[np.ndarray, Solve]:
    """`x` with `(J^T J + diag(damping)) x = b` over the `free` columns (the others
    0), by the arrow's Schur complement: the texel block solved for the right-hand
    side and the border's columns (`_TexelSolver`), then the globals' small dense
    system, then the texels back."""
    t = normal.tt.shape[0]
    free = np.asarray(free, dtype=bool)
    texels = _TexelSolver(normal, damping, free, groups, rtol=rtol, maxiter=maxiter,
                          direct_limit=DIRECT_LIMIT if direct_limit is None else direct_limit)
    g_free = np.flatnonzero(free[t:])
    border = normal.tg[:, g_free]
    solved = texels.solve(np.concatenate([b[:t, None], border], axis=1))
    x = np.zeros(len(b))
    if len(g_free):
        schur = (normal.gg[np.ix_(g_free, g_free)] + np.diag(damping[t:][g_free])
                 - border.T @ solved[:, 1:])
        x_g = np.linalg.lstsq(schur, b[t:][g_free] - border.T @ solved[:, 0], rcond=None)[0]
        x[t + g_free] = x_g
        x[:t] = solved[:, 0] - solved[:, 1:] @ x_g
    else:
        x[:t] = solved[:, 0]
    return x, texels.record


def _scaling(diag: np.ndarray) -> np.ndarray:
    """The damping's scaling `D`: the normal matrix's diagonal, held to at least
    `MIN_SCALING` times its mean over the free entries (Ceres clamps it too): an entry
    the targets barely see, whose scaled step would be as long as a well-seen one's,
    moves only as far as its information takes it."""
    free = diag > 0
    floor = MIN_SCALING * (float(np.mean(diag[free])) if free.any() else 1.0)
    return np.maximum(diag, floor)


@dataclasses.dataclass(frozen=True)
class Outcome:
    """Where `levenberg_marquardt` ended, how, after how many steps, and the linear
    solves' iterations."""

    x: np.ndarray
    status: str
    steps: int
    iterations: int


def levenberg_marquardt(x0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                        linearise: Callable[[np.ndarray], Linearised],
                        residual: Callable[[np.ndarray], np.ndarray], groups: Groups, *,
                        max_steps: int, rtol: float, atol: float,
                        on_step: Callable[[np.ndarray, float], None] | None = None,
                        floor: float = 0.0, linear_rtol: float = 1e-6,
                        first: Linearised | None = None) -> Outcome:
    """Minimise `0.5 |r(x)|^2` within the bounds `[lo, hi]` (per entry).

    A step solves `(J^T J + lam D) d = -J^T r`, `D` the normal matrix's diagonal
    (`_scaling`: held to `MIN_SCALING` of its mean), `lam` from `LAMBDA0`, and is
    clipped to the bounds; it is taken where it does not raise the loss (as lumo's
    optimistix `lm`), and `lam` follows Madsen, Nielsen and Tingleff (down by
    `max(1/3, 1 - (2 rho - 1)^3)` on a taken step, up by 2, 4, 8, ... on a refused
    one). Columns no residual depends on are left at `x0`. It ends `successful` when a
    step moves every entry by less than `atol + rtol |x|` (at the renders' float32
    rounding a step no longer lowers the loss, `lam` grows and the steps shrink), or
    whose predicted reduction of the loss is below `floor` (the loss that the renders'
    rounding alone gives), else `max_steps_reached`.

    `on_step(x, loss)` is called at each point whose Jacobian is evaluated; `first`
    is `linearise(x0)` where the caller has it.
    """
    x = np.clip(np.asarray(x0, dtype=np.float64), lo, hi)
    J = linearise(x) if first is None else first
    sums = J.sums()
    cost = 0.5 * sums.squares
    if on_step:
        on_step(x, cost)
    lam, nu = LAMBDA0, 2.0
    steps = iterations = 0
    status = "max_steps_reached"
    while steps < max_steps:
        _, gradient, normal = sums
        diag = normal.diagonal()
        free = diag > 0
        step, solve = solve_normal(normal, -gradient, lam * _scaling(diag), free,
                                   groups, rtol=linear_rtol)
        iterations += solve.iterations
        trial = np.clip(x + step, lo, hi)
        step = trial - x
        Jd = J.matvec(step)
        predicted = -float(gradient @ step) - 0.5 * float(Jd @ Jd)
        r = residual(trial)
        actual = cost - 0.5 * float(r @ r)
        steps += 1
        small = (bool(np.all(np.abs(step) <= atol + rtol * np.abs(trial)))
                 or 0 <= predicted < floor)
        if predicted > 0 and actual >= 0:
            rho = actual / predicted
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
            x = trial
            if small:
                status = "successful"
                break
            J = linearise(x)
            sums = J.sums()
            cost = 0.5 * sums.squares
            if on_step:
                on_step(x, cost)
        else:
            lam *= nu
            nu *= 2.0
        if small or lam > 1e16:
            status = "successful"
            break
    return Outcome(x, status, steps, iterations)


@dataclasses.dataclass(frozen=True)
class Covariance:
    """Per texel column its variance (NaN where unobserved): `marginal` (every other
    texel and the globals marginalised) where the free texels are few enough to invert
    their block (`MARGINAL_LIMIT`), else with its neighbours held (its block's
    inverse, a lower bound); `conditional`, always the latter. The globals' covariance
    with every texel marginalised."""

    texels: np.ndarray
    conditional: np.ndarray
    globals: np.ndarray
    marginal: bool

    def inflation(self) -> np.ndarray | None:
        """Per texel column, its variance inflation factor: marginal over conditional
        variance, how much of its information it shares with its neighbours and the
        globals (1: none); None where the marginal variances are not computed."""
        if not self.marginal:
            return None
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.texels / self.conditional


# Up to this many free texel entries, their marginal variances come from the dense
# inverse of the texel block (a 4 000 x 4 000 inverse takes about a second).
MARGINAL_LIMIT = 4_000


def covariance(J: Linearised, groups: Groups, sigma2: float, *, rtol: float = 1e-8,
               ridge: float = 1e-12) -> Covariance:
    """`sigma2` times the inverse normal matrix's texel variances and the globals'
    Schur complement (see the module's docstring). Texel directions that the targets do
    not determine are held by a `ridge` (relative to each texel's diagonal): their
    variance is large and finite, and they do not take the globals' to infinity."""
    normal = Normal.of(J)
    t, g = J.sizes
    conditional = np.full(t, np.nan)
    for group, entries in zip(groups.blocks, normal.blocks(groups), strict=True):
        inverse, determined = _inverse_blocks(entries)
        diagonal = np.einsum("nii->ni", inverse)
        seen = np.einsum("nii->ni", entries) > 0
        conditional[group] = np.where(seen, sigma2 * np.where(
            determined[:, None], diagonal, np.inf), np.nan)
    diag = normal.tt.diagonal()
    free = np.flatnonzero(diag > 0)
    damping = np.concatenate([ridge * diag, np.zeros(g)])
    marginal = len(free) <= MARGINAL_LIMIT
    if marginal:
        A = normal.tt[free][:, free].toarray() + np.diag(ridge * diag[free])
        inverse = np.linalg.inv(A)
        border = inverse @ normal.tg[free]
        schur = normal.gg - normal.tg[free].T @ border
        covariance_g = np.linalg.pinv(schur)
        texels = np.full(t, np.nan)
        texels[free] = sigma2 * (np.diag(inverse)
                                 + np.einsum("ij,jk,ik->i", border, covariance_g, border))
        return Covariance(texels, conditional, sigma2 * covariance_g, True)
    if g == 0:
        return Covariance(conditional, conditional, np.zeros((0, 0)), False)
    solver = _TexelSolver(normal, damping, diag > 0, groups, rtol=rtol, maxiter=2000,
                          direct_limit=DIRECT_LIMIT)
    schur = normal.gg - normal.tg.T @ solver.solve(normal.tg)
    return Covariance(conditional, conditional, sigma2 * np.linalg.pinv(schur), False)
