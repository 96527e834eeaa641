"""The SLIM model: nodes with support spheres and low-degree polynomials in
local, radius-scaled coordinates (slim_model); the one kernel for those
polynomials' values and derivatives, and their monomial basis (polynomial);
the one Newton projector onto a zero set (projection); cubic nodes reduced
to their best quadrics, for .slim2t (degree_reduction)."""

from .polynomial import N_COEFFS, N_MONOMIALS, PolynomialJet, coefficient_columns, evaluate_jet
from .projection import newton_project, project_local
from .slim_model import SlimModel

__all__ = ["N_COEFFS", "N_MONOMIALS", "PolynomialJet", "SlimModel", "coefficient_columns", "evaluate_jet",
           "newton_project", "project_local"]
