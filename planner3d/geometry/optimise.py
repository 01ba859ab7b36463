"""Checked optimiser results: a fit that did not converge is an error that names it, never a guess.

``scipy.optimize.least_squares`` returns whatever it has when it stops, converged or not (status 0:
out of evaluations, -1: bad input); ``scipy.optimize.minimize`` likewise (``success`` False). Every
fit in the planner goes through ``require_converged`` (one line at the call), or ``converged``
where a failed start is one candidate among several.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planner3d.errors import ConvergenceError

if TYPE_CHECKING:  # for the annotations only: importing scipy.optimize costs about a second on a busy machine
    from scipy.optimize import OptimizeResult


def converged(result: OptimizeResult, max_cost: float | None = None) -> bool:
    """Whether an optimiser result converged: success (least_squares status > 0), a finite cost and
    finite parameters, and the cost (least_squares: ½ Σ r², minimize: f) at most ``max_cost``."""
    cost = _cost(result)
    return bool(
        result.success
        and np.isfinite(cost)
        and np.all(np.isfinite(result.x))
        and (max_cost is None or cost <= max_cost)
    )


def require_converged(result: OptimizeResult, what: str, max_cost: float | None = None) -> OptimizeResult:
    """``result`` if it converged (``converged``), else ConvergenceError naming ``what``.

    Args:
        result: from ``scipy.optimize.least_squares`` or ``scipy.optimize.minimize``.
        what: the fit, for the message ("the joint refinement of view 0deg").
        max_cost: an upper bound on the final cost where one is meaningful, or None.

    Raises:
        ConvergenceError: not converged, a non-finite cost or parameter, or the cost above ``max_cost``.
    """
    if converged(result, max_cost):
        return result
    cost = _cost(result)
    if not result.success:
        reason = f"status {getattr(result, 'status', '?')}: {result.message}"
    elif not (np.isfinite(cost) and np.all(np.isfinite(result.x))):
        reason = "a non-finite cost or parameter"
    else:
        reason = f"final cost {cost:.6g} above the bound {max_cost:.6g}"
    raise ConvergenceError(f"{what} did not converge ({reason}; {getattr(result, 'nfev', '?')} evaluations)")


def _cost(result: OptimizeResult) -> float:
    return float(result.cost if "cost" in result else result.fun)
