"""Play one episode of a policy in an env and measure it."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from lapctl.errors import ConfigurationError
from lapctl.policies.base import Policy
from lapctl.task import CONTROL_PERIOD_S

__all__ = ["EpisodeResult", "run_episode", "policy_seed", "check_policy_fits"]


def policy_seed(seed: int) -> int:
    """The policy's own seed for an episode seeded ``seed``.

    Gymnasium's ``np_random(seed)`` is ``np.random.default_rng(seed)``; a
    policy seeded with the same number would draw the very bits that placed
    the instrument. A derived, independent stream avoids that.

    >>> policy_seed(3) != 3
    True
    """
    return int(np.random.SeedSequence([int(seed), 0x9071C7]).generate_state(1)[0])


@dataclass(frozen=True)
class EpisodeResult:
    """Measurements of one episode.

    Errors are in the observation's pixels (``center_error_px``) and in
    normalised size (``size_error``, ``|size - size0|``): for recovery at the
    last step, for tracking averaged over the steps. ``camera_moves`` counts the
    steps in which the arm moved (``camera_moves_per_min`` the same per minute of
    simulated time, a camera that chases breathing moves often);
    ``camera_path_m`` is the length of the path of the camera's optical centre;
    ``time_in_view`` the fraction of steps with both instruments in view
    (``info["both_in_view"]``; ``None`` with one instrument, whose episode fails
    as soon as its marker nears the border). These three are ``None`` in
    episodes read from a journal written before they existed.

    ``joint_travel_rad`` and ``joint_travel_m`` sum ``info["q"]``'s motion: the
    eight-joint arm's joints 5-7 and 8, on a serial arm the scope coordinates (pan,
    tilt, roll; insertion). ``limit_violations`` counts the steps with a joint of the physical arm
    (``info["arm_q"]``, the env's ``robot``) outside its limits, and
    ``max_rcm_error_m`` is the largest ``info["rcm_error"]`` (the physical arm's:
    a serial arm's software RCM), ``mean_rcm_error_m`` its mean over the steps. ``max_horizon_error_deg`` is the largest
    ``|info["horizon_error_deg"]|`` over the episode, start included
    (:mod:`lapctl.kinematics.horizon`); ``None`` where the env does not report it
    (or never had a defined horizon) and in older journals.
    ``min_clearance_arm_tissue_m`` and ``min_clearance_self_m`` are a serial arm's
    least distances over the episode, start included: of any of its capsules
    (links and scope) from the tissue (coal's to the plane; in D the cavity's
    tangent-plane distance, :mod:`lapctl.kinematics.tissue_surface`), and between
    its checked link pairs (coal)
    (``info["clearance_arm_tissue_m"]``, ``info["clearance_self_m"]``; ``None`` on
    the eight-joint arm, whose links stand outside the patient).
    """

    seed: int
    success: bool
    steps: int
    center_error_px: float
    size_error: float
    time_in_tolerance: float
    camera_moves: int
    joint_travel_rad: float
    joint_travel_m: float
    max_rcm_error_m: float
    limit_violations: int
    min_clearance_tissue_m: float
    policy_ms: float
    step_ms: float
    trace_xy: tuple[tuple[float, float], ...] = ()
    camera_moves_per_min: float | None = None
    camera_path_m: float | None = None
    time_in_view: float | None = None
    max_horizon_error_deg: float | None = None
    mean_rcm_error_m: float | None = None
    min_clearance_arm_tissue_m: float | None = None
    min_clearance_self_m: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        d = asdict(self)
        d["trace_xy"] = [list(p) for p in self.trace_xy]
        return d


def _policy_arm(policy: Any) -> Any:
    """The scope model a model-based policy computes with (its own or its controller's), if any."""
    for p in (policy, getattr(policy, "policy", None)):  # the gated controller wraps one
        for arm in (getattr(p, "arm", None), getattr(getattr(p, "controller", None), "arm", None)):
            if hasattr(arm, "scope_angle_deg"):
                return arm
    return None


def check_policy_fits(policy: Any, env: gym.Env[Any, Any]) -> None:
    """Refuse a policy that would silently play another env than this one.

    A model-based policy (IBVS, the autocamera rule) whose scope model has another
    scope angle than the env's computes with the wrong camera Jacobian and
    horizon: it is refused (build it with ``arm=env.unwrapped.arm``).

    A policy with a ``check_env(env)`` method (or wrapping one as ``dqn``) is
    asked: :meth:`lapctl.policies.dqn.policy.DQNController.check_env` refuses
    an env whose actions are not its network's (a network trained without roll
    in an env with ``roll=True``, or the reverse). Other policies (a
    model-based controller that never rolls, a random policy) are left to play.

    Raises:
        ConfigurationError: For such a policy or network.
    """
    unwrapped: Any = env.unwrapped
    arm: Any = _policy_arm(policy)
    env_arm: Any = getattr(unwrapped, "arm", None)
    if arm is not None and hasattr(env_arm, "scope_angle_deg"):
        if arm.scope_angle_deg != env_arm.scope_angle_deg:
            raise ConfigurationError(
                f"the policy computes with a {arm.scope_angle_deg} deg scope, the env has a "
                f"{env_arm.scope_angle_deg} deg scope: build the policy with "
                "arm=env.unwrapped.arm (the env's scope model)"
            )
    inner = getattr(policy, "dqn", policy)
    check = getattr(inner, "check_env", None)
    if callable(check):
        check(env)


def run_episode(
    env: gym.Env[Any, Any], policy: Policy, seed: int, task: str, keep_trace: bool = False
) -> EpisodeResult:
    """Reset ``env`` with ``seed``, play ``policy`` to the end, return the measurements."""
    check_policy_fits(policy, env)
    obs, info = env.reset(seed=seed)
    policy.reset(seed=policy_seed(seed))
    unwrapped: Any = env.unwrapped
    arm = unwrapped.arm
    robot = getattr(unwrapped, "robot", arm)  # the physical arm (info["arm_q"] its joints)
    lower, upper = robot.lower - 1e-9, robot.upper + 1e-9
    width = obs.shape[1]
    target = np.asarray(info["target_features"], dtype=float)
    q_prev = np.asarray(info["q"], dtype=float)
    c_prev = arm.camera_pose(q_prev)[:3, 3]
    path_m = 0.0
    in_view: list[bool] = []
    centre_errs, size_errs, in_tol = [], [], []
    moves = 0
    travel_rad = travel_m = 0.0
    max_rcm = float(info["rcm_error"])
    sum_rcm = max_rcm
    horizon: list[float] = []
    _add_horizon(horizon, info)
    violations = 0
    min_clear = float(info["clearance_tissue_m"])
    arm_clear = {k: [float(info[k])] for k in _ARM_CLEARANCES if k in info}
    policy_s = step_s = 0.0
    f0 = info["features"]
    trace: list[tuple[float, float]] = [(float(f0[0]), float(f0[1]))] if keep_trace else []
    steps = 0
    success = False
    while True:
        t0 = time.perf_counter()
        action = policy.act(obs, info)
        t1 = time.perf_counter()
        obs, _, terminated, truncated, info = env.step(action)
        t2 = time.perf_counter()
        policy_s += t1 - t0
        step_s += t2 - t1
        steps += 1
        q = np.asarray(info["q"], dtype=float)
        dq = np.abs(q - q_prev)
        if np.any(dq > 0):
            moves += 1
            c = arm.camera_pose(q)[:3, 3]
            path_m += float(np.linalg.norm(c - c_prev))
            c_prev = c
        travel_rad += float(dq[:3].sum())
        travel_m += float(dq[3])
        q_prev = q
        qa = np.asarray(info.get("arm_q", q), dtype=float)
        violations += int(np.any(qa < lower) or np.any(qa > upper))
        _add_horizon(horizon, info)
        max_rcm = max(max_rcm, float(info["rcm_error"]))
        sum_rcm += float(info["rcm_error"])
        min_clear = min(min_clear, float(info["clearance_tissue_m"]))
        for k, values in arm_clear.items():
            values.append(float(info[k]))
        f = np.asarray(info["features"], dtype=float)
        finite = bool(np.all(np.isfinite(f)))
        if "both_in_view" in info:
            in_view.append(bool(info["both_in_view"]))
        centre_errs.append(
            float(np.linalg.norm(f[:2] - target[:2]) * width / 2) if finite else np.inf
        )
        size_errs.append(float(abs(f[2] - target[2])) if finite else np.inf)
        in_tol.append(bool(info["in_tolerance"]))
        if keep_trace and finite:
            trace.append((float(f[0]), float(f[1])))
        if terminated or truncated:
            success = bool(info.get("success", False))
            break
    if task == "recover":
        c_err, s_err = centre_errs[-1], size_errs[-1]
    else:
        c_err, s_err = float(np.mean(centre_errs)), float(np.mean(size_errs))
    return EpisodeResult(
        seed=int(seed),
        success=success,
        steps=steps,
        center_error_px=c_err,
        size_error=s_err,
        time_in_tolerance=float(np.mean(in_tol)),
        camera_moves=moves,
        joint_travel_rad=travel_rad,
        joint_travel_m=travel_m,
        max_rcm_error_m=max_rcm,
        limit_violations=violations,
        min_clearance_tissue_m=min_clear,
        policy_ms=1e3 * policy_s / steps,
        step_ms=1e3 * step_s / steps,
        trace_xy=tuple(trace),
        camera_moves_per_min=60.0 * moves / (steps * CONTROL_PERIOD_S),
        camera_path_m=path_m,
        time_in_view=float(np.mean(in_view)) if in_view else None,
        max_horizon_error_deg=max(horizon) if horizon else None,
        mean_rcm_error_m=sum_rcm / (steps + 1),  # the start and every step
        **{f"min_{k}": min(v) for k, v in arm_clear.items()},
    )


#: A serial arm's coal clearances in the info (its capsules from the tissue, its links' pairs).
_ARM_CLEARANCES = ("clearance_arm_tissue_m", "clearance_self_m")


def _add_horizon(values: list[float], info: Any) -> None:
    """Append ``|info["horizon_error_deg"]|`` where it is reported and defined."""
    h = info.get("horizon_error_deg")
    if h is not None and np.isfinite(h):
        values.append(abs(float(h)))
