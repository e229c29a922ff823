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

The software RCM (``lapctl.kinematics.RcmFollower``) on the 7-joint arms:
``RcmFollower.qp_step`` (Jacobians, RCM rows, limits, clearance rows, DAQP)
on states and targets of a seeded random walk of scope steps, timed with all
constraints, without the clearance rows, through qpsolvers instead of
DAQP's own call, and with scenario D's cavity floor as the tissue
(``CavityShape.random(seed)``: the height-field rows; ``ratio_to_plane`` =
its step / the plane's, problem by problem in the same run) (``ratio`` = step / the IBVS-QP daqp step timed interleaved
with it, problem by problem; the "<= 100 us" target is about 2.3x the IBVS
step's recorded 43 us), and the RCM error over the walk (max and mean):
the record ``perf_qp_rcm`` (``--rcm-only`` writes only it).

Usage::

    .venv/bin/python benchmarks/perf_qp.py [--problems 400] [--repeats 30] [--seed 0] \
        [--rcm-steps 300] [--rcm-only] [--out benchmarks/results/perf_qp]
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
from lapctl.kinematics import LaparoscopeArm, RcmFollower, make_arm
from lapctl.policies.ibvs.controller import IBVSController
from lapctl.policies.ibvs.qp_solver import DEFAULT_QP_SOLVER, QP_SOLVERS, solve_qp
from lapctl.sim.cavity import CavityShape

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


#: One random scope step of each coordinate: the paper's 2 deg and 10 mm, roll 5 deg.
SCOPE_STEP = np.array([np.deg2rad(2.0), np.deg2rad(2.0), np.deg2rad(5.0), 0.010])


def rcm_walk(follower: RcmFollower, n: int, seed: int) -> tuple[list, np.ndarray, float]:
    """A seeded random walk of scope steps: the QP problems met on it, the RCM errors, and
    how many pair distances coal measured per QP (the conservative bounds skip the rest)."""

    arm = follower.arm
    rng = np.random.default_rng(seed)
    lo, hi = arm.scope_reference.lower, arm.scope_reference.upper
    q, s = arm.home(), arm.scope_home()
    problems, rcm = [], []
    qps = 0
    measured0 = follower.collision.pairs_measured
    for _ in range(n):
        delta = np.zeros(4)
        k = rng.integers(4)
        delta[k] = rng.choice([-1.0, 1.0]) * SCOPE_STEP[k]
        s = np.clip(s + delta, lo, hi)
        problems.append((q, arm.scope_pose(s)))
        out = follower.step(q, s)
        qps += out.iterations + out.converged  # a converged step ends on a QP it does not apply
        q = out.q
        rcm.append(out.rcm_error_m)
    pairs_per_qp = (follower.collision.pairs_measured - measured0) / max(qps, 1)
    return problems, np.array(rcm), pairs_per_qp


def rcm_rows(args: argparse.Namespace, ibvs_step) -> list[dict]:
    """The software-RCM rows: per arm, the QP step timed three ways, and the walk's RCM error.

    ``ibvs_step(k)`` runs the IBVS-QP daqp step of problem ``k``; it is timed
    interleaved with the variants, problem by problem, so that the ratios see
    the same machine load.
    """
    import pinocchio as pin

    rows = []
    for name in ("lbr-iiwa", "panda"):
        arm = make_arm(name, scope_angle_deg=30)
        full = RcmFollower(arm)
        problems, rcm, pairs_per_qp = rcm_walk(full, args.rcm_steps, args.seed)
        targets = [(q, pin.SE3(T)) for q, T in problems]
        variants = {
            "all constraints": full,
            "no clearance rows": RcmFollower(arm, constraints=()),
            "via qpsolvers": RcmFollower(arm, daqp_api=False),
            "cavity floor (D)": RcmFollower(arm, tissue=CavityShape.random(args.seed)),
        }
        times: dict[str, list[float]] = {label: [] for label in (*variants, "ibvs")}
        for k, (q, T) in enumerate(targets):
            times["ibvs"].append(1e6 * median_s(lambda k=k: ibvs_step(k), args.repeats))
            for label, follower in variants.items():
                times[label].append(
                    1e6 * median_s(lambda q=q, T=T, f=follower: f.qp_step(q, T), args.repeats)
                )
        ibvs_us = float(np.median(times["ibvs"]))
        via = variants["via qpsolvers"]
        dev = max(float(np.abs(via.qp_step(q, T) - full.qp_step(q, T)).max()) for q, T in targets)
        to_plane = float(
            np.median(np.array(times["cavity floor (D)"]) / np.array(times["all constraints"]))
        )
        for label in variants:
            rows.append(
                {
                    "arm": name,
                    "variant": label,
                    "step_us": float(np.median(times[label])),
                    "step_us_p90": float(np.percentile(times[label], 90)),
                    "ibvs_daqp_step_us": ibvs_us,
                    "ratio_to_ibvs_daqp": float(np.median(times[label])) / ibvs_us,
                    "max_dev": dev if label == "via qpsolvers" else None,
                    "coal_pairs_per_qp": pairs_per_qp if label == "all constraints" else None,
                    "ratio_to_plane": to_plane if label == "cavity floor (D)" else None,
                    "checked_pairs": len(full.collision.pairs),
                    "rcm_max_m": float(rcm.max()),
                    "rcm_mean_m": float(rcm.mean()),
                }
            )
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--problems", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rcm-steps", type=int, default=300)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/perf_qp"))
    ap.add_argument(
        "--rcm-only", action="store_true", help="only the software-RCM record (perf_qp_rcm)"
    )
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")  # OSQP's deprecation chatter; failures are counted
    if args.rcm_only:
        return rcm_main(args)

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
    return rcm_main(args)


def rcm_main(args: argparse.Namespace) -> int:
    """The software-RCM record, ``perf_qp_rcm``: its rows against the IBVS-QP daqp step."""
    arm = LaparoscopeArm()
    problems = make_problems(arm, args.problems, args.seed)
    ibvs = IBVSController(arm, solver="daqp")
    rcm = rcm_rows(args, lambda k: ibvs.solve(*problems[k % len(problems)], TARGET))
    rcm_table = md_table(
        "arm (30 deg scope) | QP step | median (us) | p90 (us) | IBVS-QP daqp step, same run (us) "
        "| ratio | max dev vs DAQP's call (rad, m) | walk: us per QP in step() "
        "| walk RCM error max (mm) | mean (mm)",
        (
            f"{r['arm']} | {r['variant']} | {r['step_us']:.1f} | {r['step_us_p90']:.1f} "
            f"| {r['ibvs_daqp_step_us']:.1f} | {r['ratio_to_ibvs_daqp']:.2f} | "
            + ("-" if r["max_dev"] is None else f"{r['max_dev']:.1e}")
            + " | "
            + (
                "-"
                if r["coal_pairs_per_qp"] is None
                else f"{r['coal_pairs_per_qp']:.2f} of {r['checked_pairs']}"
            )
            + f" | {1e3 * r['rcm_max_m']:.4f} | {1e3 * r['rcm_mean_m']:.5f}"
            for r in rcm
        ),
    )
    head = provenance(numpy=np.__version__)
    result = {
        **head,
        "rcm_steps": args.rcm_steps,
        "seed": args.seed,
        "repeats": args.repeats,
        "rcm_follower": rcm,
    }
    page = (
        "# The software RCM: `RcmFollower.qp_step` on the 7-joint arms\n\n"
        f"Command: `{head['command']}`\n\n"
        f"{args.rcm_steps} scope steps of a seeded random walk (seed {args.seed}) per arm, "
        "a 30 degree scope; each step's first QP timed "
        f"{args.repeats} times (median per problem, then over problems), interleaved problem "
        "by problem with the IBVS-QP daqp step (`IBVSController.solve`) on the IBVS problems "
        "of this script; ratio = QP step / that IBVS step. `walk: coal pair distances` = "
        "how many link pairs coal measured per QP inside `RcmFollower.step` along the walk "
        "(the conservative bounds skip the others); "
        "dev = the largest difference of the step through qpsolvers from DAQP's own call. "
        "`cavity floor (D)`: the same problems with `CavityShape.random(seed)` as the tissue "
        "(the height-field rows); its step over the plane's (all constraints), median over "
        "problems: "
        + ", ".join(
            f"{r['arm']} {r['ratio_to_plane']:.2f}" for r in rcm if r["ratio_to_plane"] is not None
        )
        + ".\n\n"
        f"{rcm_table}\nEnvironment: {json.dumps(head['machine'])}\n"
    )
    write_record(args.out / "perf_qp_rcm", result, page)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
