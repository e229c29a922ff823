"""The QP back-end of the IBVS controller: qpsolvers, with the solver chosen by name.

The default, ``"daqp"``, was chosen by measurement: ``benchmarks/perf_qp.py``
compares DAQP, OSQP, quadprog and ProxQP on the controller's own problems
(median time per solve and agreement of the solutions); the recorded results are
in ``benchmarks/results/perf_qp.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import qpsolvers
import scipy.sparse as sp

from lapctl.errors import SolverError

__all__ = ["QP_SOLVERS", "DEFAULT_QP_SOLVER", "SOLVER_OPTIONS", "check_solver", "solve_qp"]

#: Solvers the controller supports (all are dependencies of lapctl).
QP_SOLVERS: tuple[str, ...] = ("daqp", "osqp", "quadprog", "proxqp")
#: The fastest of :data:`QP_SOLVERS` on the controller's problems (see the module docstring).
DEFAULT_QP_SOLVER: str = "daqp"
#: Tolerances passed to the iterative solvers (the Hessian is normalised to unit
#: trace per variable); the benchmark measures how closely they then agree.
SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    "osqp": {"eps_abs": 1e-7, "eps_rel": 1e-7},
    "proxqp": {"eps_abs": 1e-8},
}
_SPARSE = frozenset({"osqp"})


def check_solver(name: str) -> str:
    """Return ``name`` if it is a supported and installed QP solver, else raise.

    Raises:
        SolverError: For an unknown or missing solver.

    Example:
        >>> check_solver("daqp")
        'daqp'
        >>> check_solver("simplex")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        lapctl.errors.SolverError: unknown QP solver 'simplex'; supported: daqp, osqp, ...
    """
    if name not in QP_SOLVERS:
        raise SolverError(f"unknown QP solver {name!r}; supported: {', '.join(QP_SOLVERS)}")
    if name not in qpsolvers.available_solvers:
        raise SolverError(
            f"QP solver {name!r} is not installed; installed: "
            f"{', '.join(s for s in QP_SOLVERS if s in qpsolvers.available_solvers)}"
        )
    return name


def solve_qp(
    P: np.ndarray,
    c: np.ndarray,
    G: np.ndarray | None,
    h: np.ndarray | None,
    lb: np.ndarray,
    ub: np.ndarray,
    solver: str,
) -> np.ndarray:
    """Minimise ``½ xᵀPx + cᵀx`` s.t. ``Gx ≤ h``, ``lb ≤ x ≤ ub`` with ``solver``.

    ``solver`` must have passed :func:`check_solver` (not re-checked here: hot path).

    Raises:
        SolverError: When the solver fails or returns no finite solution.

    Example:
        >>> import numpy as np
        >>> x = solve_qp(np.eye(2), np.array([-2.0, 0.5]), None, None,
        ...              -np.ones(2), np.ones(2), "daqp")
        >>> x.round(6).tolist()
        [1.0, -0.5]
    """
    if solver in _SPARSE:
        P_in: Any = sp.csc_matrix(P)
        G_in: Any = None if G is None else sp.csc_matrix(G)
    else:
        P_in, G_in = P, G
    try:
        x = qpsolvers.solve_qp(
            P_in, c, G_in, h, lb=lb, ub=ub, solver=solver, **SOLVER_OPTIONS.get(solver, {})
        )
    except (qpsolvers.QPError, ValueError, ArithmeticError) as exc:
        raise SolverError(f"QP solver {solver!r} failed: {exc}") from exc
    if x is None or not np.isfinite(x).all():
        raise SolverError(f"QP solver {solver!r} found no solution (infeasible or ill-posed QP)")
    return np.asarray(x, dtype=float)
