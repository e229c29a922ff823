"""Why the DQN's recovery episodes fail: a replay of every failure of a recorded cell.

The paper's failure analysis (Sect. 6) says that its failures start at the very
edge of the view and either need more than 40 steps or "move straight to
failure". This script makes the same analysis of any recorded recovery cell
(a ``lapctl bench --suite scenarios``, ``lapctl bench`` or ``lapctl eval`` folder): it re-derives the
cell's episode seeds (``episode_seeds(meta seed, cell, n)``), replays each
failed episode with the same model and checks that the replay fails again
(the runs are deterministic), then reports for each failure

* the start features (x, y, size) and the target;
* how it ended: ``timeout`` (the step limit), or ``out of box`` after *k*
  steps with the feature(s) that left the failure box;
* the actions the DQN took, and its Q values at the start;
* the one-step counterfactual: from the same start, which of the six actions
  would *not* have ended the episode at once (only for first-step failures).

With ``--all-starts`` it also resets every episode of the cell to draw the
start states (x, y, size) of all episodes with the failures marked
(``failures.png``).

Usage::

    .venv/bin/python benchmarks/dqn_failures.py --results benchmarks/results/suite_scenarios \\
        --scenario A --all-starts --out benchmarks/results/dqn_failures_A

writes ``failures.json`` and ``failures.md`` (and ``failures.png``) under ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch
from _common import load_record, main_guard, md_table, provenance, write_record

from lapctl._files import atomic_write_file
from lapctl.errors import ConfigurationError
from lapctl.evaluation.cells import Cell, episode_seeds
from lapctl.evaluation.controllers import build_controller
from lapctl.evaluation.episode import policy_seed
from lapctl.evaluation.report import check_out_dir
from lapctl.kinematics.actions import DISCRETE_ACTIONS
from lapctl.policies.dqn.labels import is_hard_start
from lapctl.task import TaskSpec, make_env

FEATURES = ("x", "y", "size")
N_ACTIONS = len(DISCRETE_ACTIONS)


def _load_record(folder: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    _, results, meta = load_record(folder)
    if not all(isinstance(e, dict) for e in meta.get("controllers") or []):
        raise ConfigurationError(f"{folder}: meta.json lists its controllers in the wrong shape")
    seed = meta.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigurationError(f"{folder}: meta.json has no episode seed (got {seed!r})")
    return results, meta


def _model_of(meta: dict[str, Any], label: str, scenario: str) -> str | None:
    """The DQN checkpoint the record used for ``label`` in ``scenario`` (None: shipped).

    A suite record lists its controllers with their models; a ``lapctl bench``
    or ``lapctl eval`` record has one ``dqn_model`` (a path, or one per scenario).
    """
    entries = meta.get("controllers")
    if entries:
        chosen = [e for e in entries if e.get("label") == label]
        if not chosen:
            raise ConfigurationError(f"the record has no controller labelled {label!r}")
        if chosen[0].get("controller") != "dqn":
            raise ConfigurationError(f"{label!r} is not a DQN controller in this record")
        model = chosen[0].get("dqn_model")
    elif label != "dqn":
        raise ConfigurationError(f"this record's only DQN is labelled 'dqn', not {label!r}")
    else:
        model = meta.get("dqn_model")
    if isinstance(model, dict):
        if scenario not in model:
            raise ConfigurationError(f"the record has no DQN model for scenario {scenario}")
        model = model[scenario]
    if model is not None and not isinstance(model, str):
        raise ConfigurationError(f"the record's DQN model is not a path: {model!r}")
    return model


def _same(a: float | None, b: Any) -> bool:
    """Two final centre errors equal (``None``: the marker was lost)."""
    if a is None or b is None:
        return a is None and b is None
    return bool(np.isclose(a, float(b), rtol=1e-9, atol=1e-6))


def _out_of_box(features: np.ndarray, spec: TaskSpec) -> list[str]:
    if not np.all(np.isfinite(features)):
        return ["lost"]
    over = spec.error(features) > spec.max_error / 2
    return [FEATURES[i] for i in np.flatnonzero(over)]


def replay(env: Any, policy: Any, seed: int, spec: TaskSpec) -> dict[str, Any]:
    """Play one episode as the record did; what happened, step by step."""
    obs, info = env.reset(seed=seed)
    policy.reset(seed=policy_seed(seed))
    start = np.asarray(info["features"], dtype=float)
    q0 = policy.decide(obs).q_values
    actions: list[int] = []
    feats = [start.tolist()]
    while True:
        action = int(policy.act(obs, info))
        obs, _, terminated, truncated, info = env.step(action)
        actions.append(action)
        f = np.asarray(info["features"], dtype=float)
        feats.append(f.tolist())
        if terminated or truncated:
            break
    success = bool(info.get("success", False))
    ending = "success" if success else ("timeout" if truncated else "out of box")
    target = np.asarray(info["target_features"], dtype=float)
    width = obs.shape[1]
    centre_err = (
        float(np.linalg.norm(f[:2] - target[:2]) * width / 2) if np.all(np.isfinite(f)) else None
    )
    return {
        "seed": int(seed),
        "start": start.tolist(),
        "success": success,
        "ending": ending,
        "steps": len(actions),
        "left_box_by": [] if ending != "out of box" else _out_of_box(f, spec),
        "actions": actions,
        "q_start": [round(float(v), 4) for v in q0],
        "last_features": feats[-1],
        "final_center_error_px": centre_err,
    }


def one_step_outcomes(env: Any, seed: int) -> list[dict[str, Any]]:
    """From the episode's start, every action once: does the episode end there?"""
    out = []
    for a in range(N_ACTIONS):
        env.reset(seed=seed)
        _, _, terminated, _, info = env.step(a)
        out.append(
            {
                "action": a,
                "ends": bool(terminated),
                "success": bool(info.get("success", False)) if terminated else False,
                "features": [round(float(v), 4) for v in info["features"]],
            }
        )
    return out


def _plot(starts: np.ndarray, failed: np.ndarray, spec: TaskSpec, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 4.8))
    try:
        sc = ax0.scatter(starts[:, 0], starts[:, 1], c=starts[:, 2], s=6, cmap="viridis")
        ax0.scatter(starts[failed, 0], starts[failed, 1], marker="x", c="red", s=60, label="failed")
        half = spec.max_error / 2
        box = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1], [-1, -1]]) * half[:2] + spec.target[:2]
        ax0.plot(box[:, 0], box[:, 1], "k--", lw=0.8, label="failure box")
        ax0.set_xlabel("start x (normalised)")
        ax0.set_ylabel("start y (normalised)")
        ax0.set_aspect("equal")
        ax0.invert_yaxis()
        fig.colorbar(sc, ax=ax0, label="start size")
        ax0.legend(loc="upper right", fontsize=8)
        r = np.abs(starts[:, 1] - spec.target[1])
        ax1.scatter(r, starts[:, 2], s=6, c="0.5", label="episodes")
        ax1.scatter(r[failed], starts[failed, 2], marker="x", c="red", s=60, label="failed")
        ax1.axhline(spec.target[2] + half[2], color="k", ls="--", lw=0.8, label="size bound")
        ax1.set_xlabel("start |y - y0|")
        ax1.set_ylabel("start size")
        ax1.legend(loc="lower left", fontsize=8)
        fig.suptitle(title)
        fig.tight_layout()
        atomic_write_file(path, lambda fh: fig.savefig(fh, format="png", dpi=110))
    finally:
        plt.close(fig)


def _markdown(report: dict[str, Any]) -> str:
    lines = [
        f"# Failures of `{report['label']}` in recovery, scenario {report['scenario']}",
        "",
        f"Command: `{report['command']}`  ",
        f"Record: `{report['record']}` ({report['episodes']} episodes, seed {report['seed']}, "
        f"model `{report['model'] or 'shipped'}`)  ",
        f"Commit: `{report['commit']}`",
        "",
        _agreement(report),
        "",
    ]

    def row(f: dict[str, Any]) -> str:
        survive = f.get("survive_step1")
        return (
            f"{f['index']} | {f['seed']} | {f['start'][0]:.3f} | {f['start'][1]:.3f} | "
            f"{f['start'][2]:.3f} | {f['ending']} | {f['steps']} | "
            f"{', '.join(f['left_box_by']) or '-'} | {_actions(f['actions'])} | "
            f"{' '.join(f'{v:.2f}' for v in f['q_start'])} | "
            f"{'-' if survive is None else (', '.join(map(str, survive)) or 'none')}"
        )

    head = "episode | seed | start x | start y | start size | ending | steps | left by | actions "
    lines.append(
        md_table(
            head + "| Q at start | actions that survive step 1", map(row, report["episodes_failed"])
        )
    )
    c = report["classes"]
    legend = ", ".join(f"{i} = {a.name}" for i, a in enumerate(DISCRETE_ACTIONS))
    lines += [
        f"Actions: {legend} (joints 5 and 6 turn the scope about the RCM, joint 8 moves it "
        "along its axis; joint8+ inserts it).",
        "",
        f"First-step failures: {c['first_step']}; later out of box: {c['later']}; "
        f"timeouts: {c['timeout']}. First-step failures with an action that survives step 1: "
        f"{c['first_step_avoidable']}.",
    ]
    if report.get("starts"):
        s = report["starts"]
        lines += [
            "",
            f"Start states of all {s['n']} episodes: {s['large_near_y_edge']} start with size above "
            f"{s['size_threshold']} and |y - y0| above {s['y_threshold']}; "
            f"{s['large_near_y_edge_failed']} of them failed "
            f"(`failures.png`).",
        ]
        if "hard" in s:
            lines += [
                "",
                f"Hard starts (`lapctl.policies.dqn.labels.is_hard_start`, what `lapctl train "
                f"--hard-starts` draws): {s['hard']} of {s['n']}; {s['hard_failed']} of them "
                f"failed, of {report['failures']} failures in all.",
            ]
    return "\n".join(lines) + "\n"


def _agreement(report: dict[str, Any]) -> str:
    n = report["failures"]
    if n == 0:
        return "No failures in this cell."
    if report["replays_agree"]:
        return (
            f"{n} failures; every replay failed again, with the recorded final centre error "
            "(the same episode)."
        )
    bad = [str(f["index"]) for f in report["episodes_failed"] if not f["matches_record"]]
    return f"{n} failures; the replays of episodes {', '.join(bad)} did NOT reproduce the record."


def _actions(actions: list[int]) -> str:
    if len(actions) <= 12:
        return " ".join(map(str, actions))
    return " ".join(map(str, actions[:10])) + f" ... ({len(actions)})"


def run(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--results", type=Path, required=True, help="a recorded bench folder")
    ap.add_argument("--scenario", default="A", help="the recovery cell's scenario (default A)")
    ap.add_argument("--label", default="dqn", help="the DQN controller's label (default dqn)")
    ap.add_argument(
        "--all-starts", action="store_true", help="also draw every episode's start state"
    )
    ap.add_argument("--out", type=Path, required=True, help="output folder")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    results, meta = _load_record(args.results)
    wanted = (args.label, "recover", args.scenario)
    cell_rec = next(
        (r for r in results if (r.get("controller"), r.get("task"), r.get("scenario")) == wanted),
        None,
    )
    if cell_rec is None:
        raise ConfigurationError(
            f"{args.results} has no recovery cell of {args.label!r} in scenario {args.scenario}"
        )
    if not isinstance(cell_rec.get("episode_success"), list):
        raise ConfigurationError(
            f"{args.results}: the record lacks per-episode successes (made by an older lapctl?)"
        )
    success = [bool(s) for s in cell_rec["episode_success"]]
    n = len(success)
    model = _model_of(meta, args.label, args.scenario)
    image_size = int(cell_rec.get("image_size") or meta.get("image_size") or 128)
    seeds = episode_seeds(meta["seed"], Cell("dqn", "recover", args.scenario), n)
    precision = str(meta.get("dqn_precision") or "fp32")
    policy, mode = build_controller(
        "dqn", "recover", args.scenario, dqn_model=model, dqn_precision=precision
    )
    env = make_env("recover", args.scenario, mode, image_size)
    spec = env.unwrapped.task
    out = check_out_dir(args.out)
    failed_idx = [i for i, s in enumerate(success) if not s]
    recorded_err = cell_rec.get("episode_center_error_px")
    if not isinstance(recorded_err, list) or len(recorded_err) != n:
        recorded_err = None
    rows = []
    try:
        for i in failed_idx:
            r = replay(env, policy, seeds[i], spec)
            r["index"] = i
            r["matches_record"] = not r["success"] and _same(
                r["final_center_error_px"],
                recorded_err[i] if recorded_err else r["final_center_error_px"],
            )
            if r["ending"] == "out of box" and r["steps"] == 1:
                r["one_step"] = one_step_outcomes(env, seeds[i])
                r["survive_step1"] = [
                    o["action"] for o in r["one_step"] if not o["ends"] or o["success"]
                ]
            rows.append(r)
            print(
                f"episode {i:5d} seed {seeds[i]:10d}: start {np.round(r['start'], 3).tolist()} "
                f"{r['ending']} after {r['steps']} steps {r['left_box_by'] or ''}"
            )
        starts_info = None
        if args.all_starts:
            starts = np.array([env.reset(seed=s)[1]["features"] for s in seeds], dtype=float)
            failed = np.array([not s for s in success])
            size_thr = round(float(spec.target[2] + spec.max_error[2] / 2 - 0.03), 3)
            y_thr = 0.75
            big = (starts[:, 2] > size_thr) & (np.abs(starts[:, 1] - spec.target[1]) > y_thr)
            hard = np.array(
                [is_hard_start({"features": f, "target_features": spec.target}) for f in starts]
            )
            starts_info = {
                "n": n,
                "hard": int(hard.sum()),
                "hard_failed": int((hard & failed).sum()),
                "size_threshold": size_thr,
                "y_threshold": y_thr,
                "large_near_y_edge": int(big.sum()),
                "large_near_y_edge_failed": int((big & failed).sum()),
            }
            _plot(
                starts,
                failed,
                spec,
                out / "failures.png",
                f"{args.label}, recovery in {args.scenario}: {int(failed.sum())} failures "
                f"in {n} starts",
            )
    finally:
        env.close()
    classes = {
        "first_step": sum(r["ending"] == "out of box" and r["steps"] == 1 for r in rows),
        "later": sum(r["ending"] == "out of box" and r["steps"] > 1 for r in rows),
        "timeout": sum(r["ending"] == "timeout" for r in rows),
        "first_step_avoidable": sum(bool(r.get("survive_step1")) for r in rows),
    }
    report = {
        **provenance(),
        "record": str(args.results),
        "label": args.label,
        "scenario": args.scenario,
        "model": model,
        "precision": precision,
        "seed": meta["seed"],
        "episodes": n,
        "failures": len(rows),
        "replays_agree": all(r["matches_record"] for r in rows),
        "classes": classes,
        "episodes_failed": rows,
        "starts": starts_info,
    }
    write_record(out / "failures", report, _markdown(report))
    return 0 if report["replays_agree"] else 1


if __name__ == "__main__":
    sys.exit(main_guard(run, None))
