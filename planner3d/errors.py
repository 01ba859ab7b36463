"""The one exception family the planner raises for bad input (a user can act on its message)."""

from __future__ import annotations


class PlannerError(ValueError):
    """Bad input or an impossible request; the message says which file, field and what was expected."""


class DegenerateConfigurationError(PlannerError):
    """The data cannot determine the quantity asked for (too few points, coplanar, collinear...)."""


class ConvergenceError(PlannerError):
    """An optimiser did not converge; the message names the fit and the solver's own reason."""
