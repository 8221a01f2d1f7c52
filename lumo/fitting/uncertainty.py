"""Standard errors and correlations of fitted values, from the Jacobian at the solution.

Near the solution of a least-squares fit the residuals are `r(x) ~ r* + J (x - x*)`.
With Gaussian image noise of variance `s^2`, the estimate's covariance is
`s^2 (J^T J)^-1`, where `s^2 = |r*|^2 / (m - p)` is estimated from the residuals
themselves (`m` residuals, `p` parameters). Passing the true `s` instead gives the
Cramer-Rao bound.

A parameter the targets carry no information about shows up as a (nearly) zero or a
nearly dependent column of `J`. lumo scales each column by the parameter's range (how
much the residuals would move, to first order, across the whole range) and flags the
columns below `rcond` times the largest; then it scales the rest to unit length and
looks at the singular values: each direction whose singular value is below `rcond`
times the largest names the parameters that dominate it. Flagged parameters are
unidentifiable and get no number; the covariance of the others is computed without
them.

The formula above trusts the residuals to be independent noise of one variance. A
rendered image's are not. Monte Carlo noise (the fit's own samples and the targets')
is largest where the image changes fastest within a pixel, at the highlight, which is
also where the Jacobian is largest: `|r|^2 / (m - p)` averages the variance over every
pixel and puts standard errors 5 to 40 times too small on what the highlight
determines. And what a model misses against a photograph (a surface flatter than
Lambert, a light a degree off) is a smooth pattern over each image, correlated across
its pixels, which the formula treats as 40,000 independent draws. Given clusters (a
label per residual), lumo uses instead the cluster-robust ("sandwich") covariance

    B M B,   B = (J^T J)^-1,   M = G / (G - 1) sum_g J_g^T r_g r_g^T J_g,

over the `G` clusters (the rows `g` of `J` and `r`): each cluster counts as one draw,
and the spread of their pulls on the parameters is the uncertainty. Clustered by pixel
(its three channels share their samples), it is the heteroscedasticity-robust covariance
of Monte Carlo and sensor noise, whatever each pixel's variance (under a filter wider
than a box, which splats a sample into several pixels, by tiles of pixels that share
samples); clustered by target, each image's misfit counts as one draw. It needs more
clusters than parameters (else `M` is singular) and is a rough estimate with few: given
several clusterings, lumo takes the first with enough clusters, else the formula above,
and says which (`covariance` and `clustered_by` in the JSON).

A fit whose targets do not share its samples takes its Jacobian from another draw of
them (`lumo.fitting.run`: the residuals `r_A` of its own, the Jacobian `J_B` of the
other): its answer is the root of `J_B^T r_A`, whose spread is `H^-1 M H^-1` with the
meat of `J_B` and `r_A` as above and the bread `H` the symmetric part of `J_B^T J_A`
(`Rows.sensitivity`), not `J^T J`: a path tracer's Jacobian at a few spp is largely
noise (`J^T J` four times `J_B^T J_A` for a Cornell box's `alpha` at 16 spp), which
`J^T J` counts as sensitivity and which would shrink the standard errors.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

RCOND = 1e-6


@dataclasses.dataclass(frozen=True)
class Rows:
    """A Jacobian `J` (m, p) and its residuals `r` (m,) in blocks of rows, each made when
    it is needed (a target's, from the renderer's images and Jacobian), so that the
    m x p of them is never held in float64 at once.

    `make(b)` gives block `b`'s `(J_b, r_b)` in float64; `clusters`, per clustering,
    `b ->` the labels of block `b`'s rows (`covariance`'s), no cluster in two blocks;
    `sensitivity`, where the Jacobian is another draw's than the residuals', `b ->` the
    Jacobian of the residuals' own draw (`J_A`; the bread is then `sym(J_b^T J_A)`).
    """

    count: int
    make: Callable[[int], tuple[np.ndarray, np.ndarray]]
    clusters: dict[str, Callable[[int], np.ndarray]] = dataclasses.field(default_factory=dict)
    sensitivity: Callable[[int], np.ndarray] | None = None

    @staticmethod
    def of(jacobian, residuals, clusters=None) -> Rows:
        """`J` and `r` (and each clustering's labels) as one block."""
        J = np.asarray(jacobian, dtype=np.float64)
        r = np.asarray(residuals, dtype=np.float64)
        return Rows(1, lambda b: (J, r), {name: _constant(labels)
                                          for name, labels in (clusters or {}).items()})

    def __iter__(self):
        for b in range(self.count):
            yield self.make(b)

    def sums(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`(J^T r, J^T J, sum J^2, sum J^4)`, the last two per column, in one pass over
        the blocks."""
        g = gram = total = fourth = None
        for J, r in self:
            squares = np.square(J)
            g = J.T @ r if g is None else g + J.T @ r
            gram = J.T @ J if gram is None else gram + J.T @ J
            total = squares.sum(axis=0) if total is None else total + squares.sum(axis=0)
            fourth = (np.square(squares).sum(axis=0) if fourth is None
                      else fourth + np.square(squares).sum(axis=0))
        if g is None or gram is None or total is None or fourth is None:
            raise ValueError("Rows.sums: no blocks (count is 0)")
        return g, gram, total, fourth


def _constant(labels) -> Callable[[int], np.ndarray]:
    """Every block's labels: those of `Rows.of`'s one block."""
    return lambda b: np.asarray(labels)


@dataclasses.dataclass(frozen=True)
class Uncertainty:
    """Standard errors (None for unidentifiable components), correlations, and `s`:
    of a fit's scalar parameters, and of its texel maps where it has them.

    `method` is `iid` (`s^2 (J^T J)^-1`) or `clustered` (the sandwich over `clusters`
    clusters, of `clustered_by`: `pixels` or `targets`); `clusters` is 0 and
    `clustered_by` empty for `iid`. A fit of texel maps (`lumo.fitting.texture_fit`)
    has `texels`, per map its counts of texels, observed and determined ones (the
    per-texel standard errors are images, in the result's `maps`), `method` says how its
    texels' and scalars' covariances were taken, and it has no correlations.
    `own_noise`: the part of each standard error that the fit's own Monte Carlo
    samples give (`own_noise`), or None where not measured.
    `caveat`: why the numbers do not describe the estimate's uncertainty (a fit that
    stopped short of a minimum); empty where they do."""

    labels: tuple[str, ...]
    standard_errors: tuple[float | None, ...]
    correlations: tuple[tuple[float | None, ...], ...]
    unidentifiable: tuple[str, ...]
    sigma: float
    condition: float
    method: str = "iid"
    clusters: int = 0
    clustered_by: str = ""
    own_noise: tuple[float | None, ...] | None = None
    caveat: str = ""
    # Per direction along which the targets do not move (a singular value below
    # `rcond`) that two or more parameters share: their labels, what the targets
    # determine of them (`product`, `ratio` or `combination`; `_trade`) and the sign of
    # each one's change along it (+1 or -1; () for a combination).
    trades: tuple[tuple[tuple[str, ...], str, tuple[int, ...]], ...] = ()
    texels: dict[str, dict[str, int]] | None = None

    def to_json(self) -> dict:
        out = {
            "labels": list(self.labels),
            "standard_errors": list(self.standard_errors),
            "unidentifiable": list(self.unidentifiable),
            "residual_sigma": self.sigma,
            "covariance": self.method,
            "meaningful": not self.caveat,
            "caveat": self.caveat,
        }
        if self.texels is not None:
            return {**out, "texels": self.texels}
        return {
            **out,
            "correlations": [list(row) for row in self.correlations],
            "condition": self.condition,
            "clusters": self.clusters,
            "clustered_by": self.clustered_by,
            "own_noise_standard_errors": (None if self.own_noise is None
                                          else list(self.own_noise)),
            "trades": [{"parameters": list(names), "determined": kind, "signs": list(signs)}
                       for names, kind, signs in self.trades],
        }


def not_at_minimum(status: str) -> str:
    """The caveat of standard errors taken where a fit that ended `status` stopped."""
    return (f"the fit ended {status}, not at a minimum: these describe the Jacobian "
            f"where it stopped, not the fitted values' uncertainty")


def covariance(jacobian: np.ndarray | Rows, residuals: np.ndarray | None, labels, *,
               scales=None, sigma: float | None = None, rcond: float = RCOND,
               clusters=None, values=None) -> Uncertainty:
    """Standard errors and correlations from `J` (m, p) and the residuals `r` (m,).

    Arguments:
        jacobian: derivatives of the residuals with respect to the physical values; or
            `Rows`, which hold the residuals and the clusters too.
        residuals: the residuals at the solution (None with `Rows`).
        labels: a name for each of the `p` columns.
        scales: the range of each parameter (default 1): the column test compares
            `|J_j| * scale_j` across columns.
        sigma: the noise's standard deviation if known (the Cramer-Rao bound);
            otherwise estimated as `sqrt(|r|^2 / (m - p))`.
        rcond: singular values below `rcond` times the largest count as zero.
        clusters: `{name: (m,) labels}`, a label per residual for each clustering
            (`targets`: the target it belongs to; `pixels`: its pixel): the
            cluster-robust covariance over the first with more clusters than
            identifiable parameters, where `sigma` is not given (with `Rows`, theirs).
        values: the parameters' values at the solution, which say whether a
            direction the targets do not see rescales them (`trades`).
    """
    if isinstance(jacobian, Rows) and (residuals is not None or clusters is not None):
        raise ValueError("covariance: Rows hold their residuals and clusters; give neither")
    rows = jacobian if isinstance(jacobian, Rows) else Rows.of(jacobian, residuals, clusters)
    labels = tuple(labels)
    p = len(labels)
    sigma_given = sigma is not None
    m, squares, gram, r_factor, meats, bread = _reduce(rows, p,
                                                       {} if sigma_given else rows.clusters)
    if sigma is None:
        sigma = float(np.sqrt(squares / max(m - p, 1)))
    norms = np.sqrt(np.diag(gram))
    scales = np.ones(p) if scales is None else np.asarray(scales, dtype=np.float64)
    reach = norms * scales
    bad = set(np.flatnonzero(~(reach > rcond * reach.max())).tolist()) if reach.max() > 0 \
        else set(range(p))
    good = [j for j in range(p) if j not in bad]
    condition = float("inf")
    trades = []
    if good:
        # The singular values and right vectors of the scaled columns, from their QR
        # factor's (p x p): those of `Js` itself, without its m x p left vectors.
        # (The factor of the scaled columns `J D` is `R D`, of a subset of them the
        # factor of `R`'s.)
        _, s, vt = np.linalg.svd(np.linalg.qr(r_factor[:, good] / norms[good], mode="r"))
        condition = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
        for k in np.flatnonzero(s < rcond * s[0]):
            weights = np.abs(vt[k])
            shared = np.flatnonzero(weights > 0.5 * weights.max())
            bad.update(good[j] for j in shared)
            if len(shared) > 1:
                # The direction in the physical values (the columns were scaled).
                direction = vt[k][shared] / norms[good][shared]
                trades.append((tuple(labels[good[j]] for j in shared),
                               *_trade(direction, None if values is None else
                                       np.asarray(values, dtype=np.float64)[
                                           [good[j] for j in shared]])))
    keep = [j for j in range(p) if j not in bad]
    se: list[float | None] = [None] * p
    corr: list[list[float | None]] = [[None] * p for _ in range(p)]
    method, groups, unit = "iid", 0, ""
    if keep:
        inverse = np.linalg.inv(bread[np.ix_(keep, keep)])
        # The iid covariance is sigma^2 times this; correlations do not depend on sigma,
        # so that a noise-free fit (sigma = 0) still reports them.
        shape = inverse @ gram[np.ix_(keep, keep)] @ inverse if rows.sensitivity else inverse
        cov = shape * sigma * sigma
        for name, (count, meat) in meats.items():
            if count <= len(keep):
                continue
            # CR1's small-sample factor G / (G - 1).
            meat = count / (count - 1) * meat[np.ix_(keep, keep)]
            sandwich = inverse @ meat @ inverse
            if np.all(np.diag(sandwich) > 0):
                cov, shape, method = sandwich, sandwich, "clustered"
                groups, unit = count, name
                break
        d = np.sqrt(np.diag(shape))
        for a, i in enumerate(keep):
            se[i] = float(np.sqrt(cov[a, a]))
            for b, j in enumerate(keep):
                corr[i][j] = float(shape[a, b] / (d[a] * d[b]))
    return Uncertainty(labels, tuple(se), tuple(tuple(row) for row in corr),
                       tuple(labels[j] for j in sorted(bad)), float(sigma), condition,
                       method, groups, unit, trades=tuple(trades))


def _trade(direction: np.ndarray, values: np.ndarray | None) -> tuple[str, tuple[int, ...]]:
    """What the targets determine of parameters whose values can move along `direction`
    without moving them, and the sign of each one's change: where it changes each one
    by the same fraction of its value (to 1e-3), `product` (fractions of both signs:
    `kd` against a light's intensity; each product of one of either sign, and each ratio
    of two of one sign) or `ratio` (all of one sign); else a `combination`, ()."""
    if values is None or np.any(values == 0):
        return "combination", ()
    relative = direction / values
    if np.ptp(np.abs(relative)) > 1e-3 * np.abs(relative).max():
        return "combination", ()
    signs = tuple(int(v) for v in np.sign(relative))
    return ("ratio" if len(set(signs)) == 1 else "product"), signs


def _cluster_index(labels: np.ndarray) -> tuple[np.ndarray, int]:
    """Each residual's cluster, numbered 0 to G - 1 in the order of the labels, and G:
    runs of equal labels counted without sorting where they are in order (a pixel's
    channels, a target's pixels), else `np.unique`'s ranks."""
    if labels.size == 0:
        return labels.astype(np.intp), 0
    step = np.diff(labels)
    if np.all(step >= 0):
        index = np.concatenate([[0], np.cumsum(step != 0)])
        return index, int(index[-1]) + 1
    unique, index = np.unique(labels, return_inverse=True)
    return index, len(unique)


# The rows of the Jacobian whose QR factor `_reduce` takes at once.
QR_ROWS = 1 << 18


def _reduce(rows: Rows, p: int, clusters: dict):
    """One pass over the rows: `(m, |r|^2, J^T J, R, meats)`, `R` the QR factor of `J`
    (p x p; block by block of `QR_ROWS` rows, the factor of the blocks' stacked factors
    being the whole one's, so that no copy of the m x p columns is made), and per
    clustering `(G, sum_g J_g^T r_g r_g^T J_g)` over its `G` clusters (`clusters[name](b)`:
    the labels of block `b`'s rows), over every column; and the bread, `J^T J` or, with
    `rows.sensitivity`, `sym(J^T J_A)`."""
    m, squares, gram, bread = 0, 0.0, np.zeros((p, p)), np.zeros((p, p))
    factors = []
    groups = dict.fromkeys(clusters, 0)
    meats = {name: np.zeros((p, p)) for name in clusters}
    for b, (J, r) in enumerate(rows):
        m += len(r)
        squares += float(r @ r)
        gram += J.T @ J
        if rows.sensitivity is not None:
            bread += J.T @ rows.sensitivity(b)
        factors += [np.linalg.qr(J[a:a + QR_ROWS], mode="r")
                    for a in range(0, J.shape[0], QR_ROWS)]
        for name, labels in clusters.items():
            index, count = _cluster_index(labels(b))
            # Each cluster's pull on the parameters, `J_g^T r_g`, summed column by column.
            pulls = np.stack([np.bincount(index, weights=J[:, j] * r, minlength=count)
                              for j in range(p)], axis=1).reshape(count, p)
            groups[name] += count
            meats[name] += pulls.T @ pulls
    r_factor = (np.zeros((p, p)) if not factors else factors[0] if len(factors) == 1
                else np.linalg.qr(np.vstack(factors), mode="r"))
    bread = gram if rows.sensitivity is None else 0.5 * (bread + bread.T)
    return (m, squares, gram, r_factor, {name: (groups[name], meats[name]) for name in meats},
            bread)


def own_noise(uncertainty: Uncertainty, rows: Rows, scales=None) -> Uncertainty:
    """`uncertainty` with the part of its standard errors that the fit's own samples
    give: `rows` hold the Jacobian and, as residuals, the fit's residuals' change from
    its own samples to another draw of them (another seed) at the solution, whose
    variance per pixel is twice the fit's own noise's; its sandwich over the rows'
    `pixels` clusters is that noise's covariance."""
    def halved(b):
        J, difference = rows.make(b)
        return J, difference / np.sqrt(2.0)

    part = covariance(Rows(rows.count, halved, rows.clusters, rows.sensitivity), None,
                      uncertainty.labels, scales=scales)
    own = tuple(None if se is None else p
                for se, p in zip(uncertainty.standard_errors, part.standard_errors, strict=True))
    return dataclasses.replace(uncertainty, own_noise=own)
