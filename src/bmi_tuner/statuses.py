"""Every status the tuner reports, as named constants (outer :class:`TuneResult` and inner BMI records).

Outer statuses (``TuneResult.status``)
--------------------------------------
CONVERGED
    ``rho(A(xi)) < target``.
MAX_ITER
    ``max_iter`` outer iterations without reaching the target.
STALLED
    The BMI returned ``dxi ~ 0`` while ``rho >= target`` (a fixed point of the iteration), or no
    step of the outer line search lowered the true ``rho``, or a BMI spent its ``bmi_time_limit`` in
    phase 1 without raising mu (out of time is no evidence of infeasibility; the message says so).
INFEASIBLE
    Only with evidence: an unstable eigenvalue that no parameter moves (a first-order certificate), or
    phase 0 found no point with ``rho(A_hat) < 1`` from ``1 + restarts`` starts and phase 1 then
    stalled with ``mu <= 0``. The message says which.
SOLVER_FAILED
    Both conic solvers returned no usable point before a feasible point was found.
EVALUATION_FAILED
    ``jacobian`` / ``sensitivity`` returned NaN or inf at an iterate after ``xi0``.
TIME_LIMIT
    The call's ``time_limit`` was spent.

Inner statuses (``IterationRecord.bmi_status``)
-----------------------------------------------
LOCAL_OPTIMUM, BMI_STALLED (trust region collapsed), KAPPA_BOUND (phase 2 stopped at the bound cond(W) <= kappa:
two consecutive rounds rejected with candidates beyond it; the point is feasible and the step is taken), MAX_INNER, BMI_TIME_LIMIT, TIME_LIMIT,
INFEASIBLE, SOLVER_FAILED, PHASE1_INCOMPLETE (phase 1 ran out of its budget while mu was still rising;
the step is taken), PHASE1_INCOMPLETE_TIME (the same, on ``bmi_time_limit``), PHASE0 (phase 0's step taken without
a BMI: it reached the target, or found no Schur point), PHASE0_STEP (the BMI did not certify phase 0's
Schur point, so phase 0's step was taken instead: no evidence of infeasibility), REFINE (a record of :mod:`bmi_tuner.refine`).
"""

from __future__ import annotations

CONVERGED = "converged"
MAX_ITER = "max_iter"
STALLED = "stalled"
INFEASIBLE = "infeasible"
SOLVER_FAILED = "solver_failed"
EVALUATION_FAILED = "evaluation_failed"
TIME_LIMIT = "time_limit"

#: Outer-loop statuses (``TuneResult.status``).
STATUSES = (CONVERGED, MAX_ITER, STALLED, INFEASIBLE, SOLVER_FAILED, EVALUATION_FAILED, TIME_LIMIT)

LOCAL_OPTIMUM = "local_optimum"
BMI_STALLED = "stalled"
KAPPA_BOUND = "kappa_bound"
MAX_INNER = "max_inner"
BMI_TIME_LIMIT = "bmi_time_limit"
PHASE1_INCOMPLETE = "phase1_incomplete"
PHASE1_INCOMPLETE_TIME = "phase1_incomplete (bmi_time_limit)"
REFINE = "refine"
PHASE0 = "phase0"
PHASE0_STEP = "phase0_step"

#: Statuses of one BMI (``IterationRecord.bmi_status``).
BMI_STATUSES = (LOCAL_OPTIMUM, BMI_STALLED, KAPPA_BOUND, MAX_INNER, BMI_TIME_LIMIT, TIME_LIMIT, INFEASIBLE, SOLVER_FAILED,
                PHASE1_INCOMPLETE, PHASE1_INCOMPLETE_TIME, PHASE0, PHASE0_STEP, REFINE)
