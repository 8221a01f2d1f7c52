"""What every evaluator of a fit's weighted residual `r` and its Jacobian `J` gives the
solvers: their sums at a point (`Sums`), asked for by `Evaluator.sums(x)`.

The evaluators: `lumo.render.sums.ResidualSums` (the traced-once passes in Dr.Jit),
`lumo.fitting.residuals.HostSums` (the host's, from the images and the Jacobian),
`lumo.fitting.shards.Shards` and `ClusterSums` (the shards' sums, added), and the
texel Jacobian's (`lumo.fitting.sparse.Linearised.sums`, its normal matrix sparse).
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import numpy as np


class Sums(NamedTuple):
    """The sums of a weighted residual `r` and its Jacobian `J` at a point."""

    squares: float  # |r|^2
    gradient: np.ndarray  # J^T r
    normal: Any  # J^T J: (P, P), or in its sparse parts (`lumo.fitting.sparse.Normal`)


class Evaluator(Protocol):
    """What a solver asks of a problem's residuals: their sums at `x`."""

    def sums(self, x) -> Sums: ...
