"""IBVS-QP compute per step, and the choice of QP solver.

Plays the same seeded set of controller problems (arm states and marker
features, some near the tissue so that the clearance row is active) through
``IBVSController`` with each solver and reports, per solver:

* ``step_us``: median time of one ``IBVSController.solve`` (Jacobian, interaction
  matrix, limits, QP) -- the number behind the "<= 50 us per step" target;
* ``qp_us``: median time of the QP alone (``lapctl.policies.ibvs.qp_solver.solve_qp``
  on the recorded problems);
* ``max_dev``: the largest deviation of the step (in step-normalised units,
  i.e. the continuous action) from DAQP's, and ``failures``.

The fastest solver whose steps agree with the active-set reference is the
default (``lapctl.policies.ibvs.qp_solver.DEFAULT_QP_SOLVER``).

Usage::

    .venv/bin/python benchmarks/perf_qp.py [--problems 400] [--repeats 30] [--seed 0] \
        [--out benchmarks/results]
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np
from _common import md_table, median_s, provenance, write_record

import lapctl.policies.ibvs.controller as ibvs_controller
from lapctl.errors import SolverError
from lapctl.kinematics import LaparoscopeArm
from lapctl.policies.ibvs.controller import IBVSController
from lapctl.policies.ibvs.qp_solver import DEFAULT_QP_SOLVER, QP_SOLVERS, solve_qp

TARGET = np.array([0.0, 0.0, 0.15])


def make_problems(arm: LaparoscopeArm, n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        q = np.array([*rng.uniform(-0.5, 0.5, 2), 0.0, rng.uniform(0.03, 0.1)])
        if i % 4 == 0:  # a quarter near the tissue: the clearance row is active
            q[3] = rng.uniform(0.12, 0.15)
        f = np.array([*rng.uniform(-0.9, 0.9, 2), rng.uniform(0.05, 0.4)])
        out.append((q, f))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--problems", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/perf_qp"))
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # OSQP's deprecation chatter; failures are counted

    arm = LaparoscopeArm()
    problems = make_problems(arm, args.problems, args.seed)
    # Record the QPs the controller builds (same for every solver), and the reference steps.
    recorded: list[tuple] = []
    original = ibvs_controller.solve_qp

    def recorder(*qp):
        recorded.append(tuple(np.array(a, copy=True) if a is not None else None for a in qp[:6]))
        return original(*qp)

    ibvs_controller.solve_qp = recorder
    ref_ctrl = IBVSController(arm, solver="daqp")
    reference = [ref_ctrl.solve(q, f, TARGET).action for q, f in problems]
    ibvs_controller.solve_qp = original
    with_rows = sum(r[2] is not None for r in recorded)

    jac_s = [
        median_s(lambda q=q: arm.camera_pose_and_jacobian(q), args.repeats) for q, _ in problems
    ]
    jac_us = 1e6 * float(np.median(jac_s))
    rows = []
    for solver in QP_SOLVERS:
        ctrl = IBVSController(arm, solver=solver)
        step_times, qp_times, devs, failures = [], [], [], 0
        for (q, f), qp, ref in zip(problems, recorded, reference, strict=True):
            try:
                u = ctrl.solve(q, f, TARGET).action
            except SolverError:
                failures += 1
                continue
            devs.append(float(np.abs(u - ref).max()))
            step_times.append(
                1e6 * median_s(lambda q=q, f=f, c=ctrl: c.solve(q, f, TARGET), args.repeats)
            )
            qp_times.append(1e6 * median_s(lambda qp=qp, s=solver: solve_qp(*qp, s), args.repeats))
        rows.append(
            {
                "solver": solver,
                "step_us": float(np.median(step_times)),
                "step_us_p90": float(np.percentile(step_times, 90)),
                "qp_us": float(np.median(qp_times)),
                "max_dev": float(np.max(devs)),
                "median_dev": float(np.median(devs)),
                "failures": failures,
            }
        )

    versions = {"numpy": np.__version__}
    for mod in ("qpsolvers", "daqp", "osqp", "quadprog", "proxsuite", "pinocchio", "coal"):
        try:
            versions[mod] = getattr(__import__(mod), "__version__", "?")
        except ImportError:
            versions[mod] = None
    head = provenance(**versions)
    table = md_table(
        "solver | step median (us) | step p90 (us) | QP only median (us) | max dev vs daqp "
        "| median dev | failures",
        (
            f"{r['solver']} | {r['step_us']:.1f} | {r['step_us_p90']:.1f} | {r['qp_us']:.1f} "
            f"| {r['max_dev']:.2e} | {r['median_dev']:.2e} | {r['failures']}"
            for r in rows
        ),
    )
    summary = (
        f"{len(problems)} problems (seed {args.seed}), {with_rows} with an active clearance row; "
        f"each timed {args.repeats} times (median per problem, then median over problems). "
        f"Jacobian and camera pose alone: {jac_us:.1f} us median. Default solver: {DEFAULT_QP_SOLVER}."
    )
    result = {
        **head,
        "problems": len(problems),
        "seed": args.seed,
        "repeats": args.repeats,
        "with_clearance_row": with_rows,
        "jacobian_us": jac_us,
        "default_solver": DEFAULT_QP_SOLVER,
        "solvers": rows,
    }
    page = (
        "# IBVS-QP: compute per step and QP solvers\n\n"
        f"Command: `{head['command']}`\n\n{summary}\n\n{table}\n"
        "step = `IBVSController.solve`: Jacobian + interaction matrix + limits + QP. "
        "dev = largest |action - daqp's action| in step-normalised units.\n\n"
        f"Environment: {json.dumps(head['machine'])}\n"
    )
    write_record(args.out / "perf_qp", result, page)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
