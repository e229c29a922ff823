"""The trained DQN as a controller: greedy actions and the move head's decision.

>>> from lapctl.policies import make_policy
>>> policy = make_policy("dqn", model_path="no/such/model.safetensors")
Traceback (most recent call last):
...
lapctl.errors.CheckpointError: checkpoint no/such/model.safetensors does not exist
"""

from __future__ import annotations

import math
import os
from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lapctl._validation import as_finite_vector, check_int, check_seed, choice, is_integer
from lapctl.errors import ActionError, ConfigurationError, VisionError
from lapctl.kinematics.actions import DISCRETE_ACTIONS, ROLL_ACTIONS, JointStep
from lapctl.kinematics.arm import LaparoscopeArm
from lapctl.policies.dqn.agent import resolve_device, warn_if_bf16_emulated
from lapctl.policies.dqn.checkpoint import load_model
from lapctl.policies.dqn.config import PRECISIONS, DQNConfig
from lapctl.policies.dqn.export import (
    RUNTIMES,
    OnnxNetwork,
    _check_against_torch,
    check_runtime,
    to_onnx,
)

__all__ = [
    "DQNController",
    "DQNDecision",
    "DEFAULT_MODEL_PATH",
    "FINE_TUNED_MODEL_PATHS",
    "shipped_model_path",
    "RUNTIMES",
    "LOOP_STATES",
    "check_trained_instruments",
]

#: States remembered per episode for loop avoidance.
_MAX_VISITED = 4096
#: What identifies a state for loop avoidance (:class:`DQNController`'s ``loop_state``).
LOOP_STATES: tuple[str, ...] = ("auto", "frame", "pose")

#: The shipped model (its model card is ``dqn_recover.json`` beside it).
DEFAULT_MODEL_PATH: Path = (
    Path(__file__).resolve().parents[2] / "assets" / "models" / "dqn_recover.safetensors"
)

#: Shipped models fine-tuned for one scenario, by scenario (cards
#: ``dqn_recover_<scenario>.json`` beside them).
FINE_TUNED_MODEL_PATHS: dict[str, Path] = {
    s: DEFAULT_MODEL_PATH.with_name(f"dqn_recover_{s}.safetensors") for s in "ABC"
}


def shipped_model_path(scenario: str | None = None) -> Path:
    """The shipped model for ``scenario``: its fine-tuned one where shipped, else the default.

    >>> shipped_model_path("C").name, shipped_model_path("A").name, shipped_model_path().name
    ('dqn_recover_C.safetensors', 'dqn_recover_A.safetensors', 'dqn_recover.safetensors')
    """
    path = FINE_TUNED_MODEL_PATHS.get(scenario) if scenario is not None else None
    return path if path is not None and path.is_file() else DEFAULT_MODEL_PATH


#: Exported graphs by model file (path, mtime, size): torch.onnx.export takes seconds,
#: and a benchmark worker builds a controller for every batch of the same file.
_ONNX_GRAPHS: dict[tuple[str, int, int], bytes] = {}


def _onnx_graph(path: Path, network: Any) -> bytes:
    """The ONNX graph of ``network``, loaded from ``path``, exported once per process."""
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _ONNX_GRAPHS:
        _ONNX_GRAPHS[key] = to_onnx(network, {"lapctl.source": path.name})
    return _ONNX_GRAPHS[key]


@dataclass(frozen=True)
class DQNDecision:
    """Both heads' outputs for one frame.

    Attributes:
        action: Greedy action of the Q head (among the actions not blocked).
        move: The move head's decision (``True``: the arm should move).
        move_probability: Softmax probability of *move*.
        q_values: Q values of all actions (float64 copy, unmasked).
        blocked: Actions excluded for this frame (see :class:`DQNController`).
    """

    action: int
    move: bool
    move_probability: float
    q_values: np.ndarray
    blocked: tuple[int, ...] = ()


class DQNController:
    """Greedy controller from a DQN model or training checkpoint.

    Reads the frame and, to rule out motions the arm cannot make, the joint
    positions ``info["q"]``; never ``info``'s ground truth of the instrument.
    With ``mask_blocked``, :meth:`act` skips actions that cannot move the arm
    (see :meth:`blocked_actions`); with ``avoid_loops``, the actions already
    chosen in an identical state of the episode (the last 4096 states). A
    state is the joint positions ``q`` and the frame's bytes, or ``q`` alone
    in a recovery env (``loop_state``): there the instrument stands still, so
    the pose is the state, while scenario D's sensor noise and breathing
    tissue make no two frames of one pose alike. In scenarios A to C, whose
    frames are a function of the pose, both keys give the same choices. The
    hold action is never excluded, and nothing is masked without
    ``info["q"]``. The docs' *The learned controller* page says why and what
    each rule measured.

    Args:
        model_path: A ``.safetensors`` model (from ``lapctl train``, or the
            shipped one when ``None``) or a training ``checkpoint.pt``.
        device: ``"cpu"`` or ``"cuda"``.
        num_threads: If given, ``torch.set_num_threads(num_threads)`` (a
            process-wide setting); ``1`` is the fastest for one frame at a time.
        mask_blocked: Exclude actions that cannot move the arm (see above).
        avoid_loops: Exclude actions already chosen in an identical state (see above).
        loop_state: What identifies a state for ``avoid_loops``: ``"frame"``
            (``q`` and the frame), ``"pose"`` (``q`` alone) or ``"auto"`` (the
            default): ``"pose"`` once :meth:`check_env` has seen a
            ``lapctl/LapRecover-v0`` env (as :func:`~lapctl.evaluation.episode.run_episode`
            shows it every episode's env), else ``"frame"``.
        arm: The arm whose joint limits apply (the envs' default arm when ``None``).
        precision: ``"fp32"`` (the default) or ``"bf16"``: the forward under
            ``torch.autocast`` in bfloat16 (a ``RuntimeWarning`` where the
            device emulates it).
        runtime: ``"torch"`` (the default) or ``"onnxruntime"``: the network
            exported (:func:`~lapctl.policies.dqn.export.to_onnx`), checked
            against torch, and run by ONNX Runtime on ``num_threads`` threads
            (1 when not given), float32 on the CPU only.

    Raises:
        CheckpointError: For a missing, corrupt, unsafe or foreign model file.
        ConfigurationError: For a model path that is not a path, a bad
            device, thread count or runtime, or
            ``"onnxruntime"`` with another precision or device, or without
            its packages.
    """

    def __init__(
        self,
        model_path: str | os.PathLike[str] | None = None,
        device: str = "cpu",
        num_threads: int | None = None,
        mask_blocked: bool = True,
        arm: LaparoscopeArm | None = None,
        avoid_loops: bool = True,
        precision: str = "fp32",
        runtime: str = "torch",
        loop_state: str = "auto",
    ) -> None:
        if model_path is not None and not isinstance(model_path, (str, os.PathLike)):
            raise ConfigurationError(
                f"model_path must be a path (str or os.PathLike) or None, "
                f"got {type(model_path).__name__}"
            )
        if model_path is not None and not isinstance(os.fspath(model_path), str):
            raise ConfigurationError("model_path must be a text path, got a bytes path")
        choice(precision, PRECISIONS, "precision")
        choice(loop_state, LOOP_STATES, "loop_state")
        check_runtime(runtime, precision)
        for name, flag in (("mask_blocked", mask_blocked), ("avoid_loops", avoid_loops)):
            if not isinstance(flag, bool):
                raise ConfigurationError(f"{name} must be True or False, got {flag!r}")
        if arm is not None and not isinstance(arm, LaparoscopeArm):
            raise ConfigurationError(
                f"arm must be a LaparoscopeArm or None, got {type(arm).__name__}"
            )
        if num_threads is not None:
            torch.set_num_threads(check_int(num_threads, "num_threads", 1))
        self.device = resolve_device(device)
        if runtime != "torch" and self.device.type != "cpu":
            raise ConfigurationError(
                f"runtime {runtime!r} runs on the CPU, got device {str(self.device)!r}"
            )
        warn_if_bf16_emulated(precision, self.device, "acting")
        self.model_path = Path(model_path) if model_path is not None else DEFAULT_MODEL_PATH
        loaded = load_model(self.model_path, self.device)
        self.network = loaded.network
        self.config: DQNConfig | None = loaded.config
        self.metadata = dict(loaded.metadata)
        self.last_decision: DQNDecision | None = None
        self.mask_blocked = mask_blocked
        self.precision = precision
        self.runtime = runtime
        self._autocast = torch.autocast(
            self.device.type, dtype=torch.bfloat16, enabled=precision == "bf16"
        )
        self._onnx: OnnxNetwork | None = None
        if runtime == "onnxruntime":
            self._onnx = OnnxNetwork(
                _onnx_graph(self.model_path, self.network), num_threads=num_threads or 1
            )
            _check_against_torch(self.network, self._onnx)
        self._arm = arm
        self._limits: tuple[tuple[int, int, bool, float, float], ...] | None = None
        self._action_steps: tuple[JointStep | None, ...] | None = None
        self._prev_q: list[float] | None = None
        self._prev_action: int | None = None
        self.avoid_loops = avoid_loops
        self.loop_state = loop_state
        self._pose_keys = loop_state == "pose"
        self._visited: OrderedDict[tuple[bytes, int], set[int]] = OrderedDict()

    @property
    def n_actions(self) -> int:
        """Number of discrete actions of the Q head."""
        return self.network.n_actions

    @property
    def action_names(self) -> tuple[str, ...]:
        """The Q head's actions in order, as the env names them (its config's task and roll).

        A model without a stored config is read by its count: 6 the paper's
        actions, 7 with hold, 8 with roll, 9 with hold and roll; any other
        count, the paper's actions as far as they go, then ``"action6"``, ...
        """
        from lapctl.sim.action_maps import DiscreteActionMap

        cfg = self.config
        layouts = (
            [(cfg.task == "track", cfg.roll)]
            if cfg is not None
            else [(False, False), (True, False), (False, True), (True, True)]
        )
        for with_hold, roll in layouts:
            names = DiscreteActionMap(with_hold=with_hold, roll=roll).names
            if len(names) == self.n_actions:
                return names
        paper = [a.name for a in DISCRETE_ACTIONS]
        return tuple(paper[i] if i < len(paper) else f"action{i}" for i in range(self.n_actions))

    def check_env(self, env: Any) -> None:
        """Refuse an env whose discrete actions are not the network's; fit ``loop_state="auto"``.

        The env's actions must be the network's, in the same order; an env may
        have the hold action beyond them (the tracking task played by a model
        without hold: it never holds, or
        :class:`~lapctl.evaluation.controllers.DQNTrackPolicy` holds for it).
        An env without discrete actions (or that does not name them) is not
        checked. :func:`lapctl.evaluation.episode.run_episode` calls this.

        The env's instrument count and focus must be the network's training's
        (:meth:`check_instruments`).

        Raises:
            ConfigurationError: For an env with other actions, more or fewer
                (roll+ and roll- with ``roll=True``, say) than the network has,
                or another instrument count or focus.
        """
        unwrapped = getattr(env, "unwrapped", env)
        self.check_instruments(
            getattr(unwrapped, "instruments", 1), getattr(unwrapped, "focus", "midpoint")
        )
        if self.loop_state == "auto":
            from lapctl.sim.envs import LapRecoverEnv  # imported already: env is one of its envs

            self._pose_keys = isinstance(unwrapped, LapRecoverEnv)
        env_names = getattr(getattr(unwrapped, "_action_map", None), "names", None)
        if env_names is None:
            return
        env_names = tuple(env_names)
        names = self.action_names
        n = len(names)
        if env_names[:n] == names and all(a == "hold" for a in env_names[n:]):
            return
        roll = bool(getattr(unwrapped, "roll", False))
        angle = getattr(unwrapped, "scope_angle_deg", 0)
        raise ConfigurationError(
            f"the policy's network has {n} action outputs ({', '.join(names)}), but this env "
            f"(roll={roll}, scope {angle} deg) has {len(env_names)} actions "
            f"({', '.join(env_names)}): train the network for this env "
            f"(DQNConfig task and roll={roll}), or make the env with roll={not roll}"
        )

    def check_instruments(self, instruments: Any, focus: Any = "midpoint") -> None:
        """Refuse an env of another instrument count or focus than the network's training.

        Raises:
            ConfigurationError: As :func:`check_trained_instruments`.
        """
        check_trained_instruments(self.config, self.model_path, instruments, focus)

    def reset(self, seed: int | None = None) -> None:
        """Start an episode; the greedy policy has no randomness, so ``seed`` is unused."""
        check_seed(seed)  # unused, but checked as every lapctl seed is
        self.last_decision = None
        self._prev_q = None
        self._prev_action = None
        self._visited.clear()

    def blocked_actions(self, q: Any) -> tuple[int, ...]:
        """Actions that cannot move the arm from joint positions ``q`` (4,).

        An action is blocked when its joint is within half a step of the limit
        it steps towards; the previous action is blocked too when it left ``q``
        unchanged. The hold action (index 6) never is.

        Raises:
            ConfigurationError: When ``q`` is not 4 finite numbers.
        """
        return self._blocked(self._joint_positions(q))

    def _blocked(self, q_arr: np.ndarray) -> tuple[int, ...]:
        """:meth:`blocked_actions` of joint positions already checked."""
        # plain Python on a handful of floats: several times faster than numpy here
        if self._limits is None:
            arm = self._arm = self._arm or LaparoscopeArm()
            self._limits = tuple(
                (
                    i,
                    st.joint_index,
                    float(st.delta) > 0,
                    float(arm.upper[st.joint_index]) - 0.5 * abs(float(st.delta)),
                    float(arm.lower[st.joint_index]) + 0.5 * abs(float(st.delta)),
                )
                for i, st in enumerate(self._steps)
                if st is not None
            )
        qs = q_arr.tolist()
        blocked = [
            i
            for i, joint, up, upper_edge, lower_edge in self._limits
            if (qs[joint] > upper_edge if up else qs[joint] < lower_edge)
        ]
        if (
            self._prev_action is not None
            and self._prev_q is not None
            and self._prev_q == qs
            and self._is_move(self._prev_action)
            and self._prev_action not in blocked
        ):
            blocked.append(self._prev_action)
            blocked.sort()
        return tuple(blocked)

    @property
    def _steps(self) -> tuple[JointStep | None, ...]:
        """The joint step of each action (``None``: hold, or an output the layout does not name)."""
        if self._action_steps is None:
            by_name = {st.name: st for st in (*DISCRETE_ACTIONS, *ROLL_ACTIONS)}
            self._action_steps = tuple(by_name.get(a) for a in self.action_names)
        return self._action_steps

    def _is_move(self, action: int) -> bool:
        steps = self._steps
        return action < len(steps) and steps[action] is not None

    def _joint_positions(self, q: Any) -> np.ndarray:
        self._arm = self._arm or LaparoscopeArm()
        return as_finite_vector(q, self._arm.n_active, "info['q'] (joint positions)")

    def decide(self, observation: np.ndarray, blocked: tuple[int, ...] = ()) -> DQNDecision:
        """Run both heads on one uint8 RGB frame ``(H, W, 3)``.

        Args:
            observation: The frame.
            blocked: Actions the greedy choice must avoid (when all are
                blocked, the plain greedy action is returned).

        Raises:
            VisionError: When the frame is not uint8 of the network's size.
            ActionError: When ``blocked`` is not a sequence of action indices.
        """
        return self._decide(self._check_frame(observation), self._check_blocked(blocked))

    def _check_blocked(self, blocked: Any) -> tuple[int, ...]:
        n = self.network.n_actions
        try:
            out = tuple(blocked)
        except TypeError as exc:
            raise ActionError(
                f"blocked must be a sequence of action indices, got {blocked!r}"
            ) from exc
        for a in out:
            if not is_integer(a) or not 0 <= a < n:
                raise ActionError(f"blocked actions must be integers in [0, {n}), got {blocked!r}")
        return tuple(int(a) for a in out)

    def _decide(self, frame: np.ndarray, blocked: tuple[int, ...]) -> DQNDecision:
        """:meth:`decide` on a frame already checked."""
        if self._onnx is not None:
            q32, move32 = self._onnx._run(frame[None])  # the frame is checked
            q = q32[0].astype(np.float64)
            logits = move32[0].tolist()
        else:
            x = torch.from_numpy(np.ascontiguousarray(frame)[None])
            if self.device.type != "cpu":
                x = x.to(self.device)
            with torch.inference_mode(), self._autocast:
                out = self.network(x)
                q = out.q[0].float().cpu().numpy().astype(np.float64)
                logits = out.move_logits[0].float().tolist()
        # softmax of two logits: P(move) = 1 / (1 + exp(l_hold - l_move))
        p_move = 1.0 / (1.0 + math.exp(min(logits[0] - logits[1], 700.0)))
        values = q.tolist()
        if blocked and len(blocked) < len(values):
            for i in blocked:
                values[i] = -math.inf
        decision = DQNDecision(
            action=max(range(len(values)), key=values.__getitem__),
            move=p_move >= 0.5,
            move_probability=p_move,
            q_values=q,
            blocked=tuple(blocked),
        )
        self.last_decision = decision
        return decision

    def act(self, observation: np.ndarray, info: Mapping[str, Any] | None = None) -> int:
        """Greedy action for ``observation`` (among unblocked actions, when ``info`` has ``q``).

        The move decision is in :attr:`last_decision`.
        """
        frame = self._check_frame(observation)
        if info is not None and not isinstance(info, Mapping):
            raise ConfigurationError(f"info must be a mapping (the env's info dict), got {info!r}")
        q = None if info is None else info.get("q")
        if q is None or not (self.mask_blocked or self.avoid_loops):
            return self._decide(frame, ()).action
        q_arr = self._joint_positions(q)
        blocked = self._blocked(q_arr) if self.mask_blocked else ()
        key = None
        if self.avoid_loops:
            # Python's hash of the frame bytes: 4x faster than blake2b, enough within an episode
            seen = 0 if self._pose_keys else hash(np.ascontiguousarray(frame).tobytes())
            key = (q_arr.tobytes(), seen)
            tried = self._visited.get(key)
            if tried:
                blocked = tuple(sorted(set(blocked) | tried))
        action = self._decide(frame, blocked).action
        if self.mask_blocked:
            self._prev_q = q_arr.tolist()
            self._prev_action = action
        if key is not None and self._is_move(action):  # hold is never a loop
            self._visited.setdefault(key, set()).add(action)
            self._visited.move_to_end(key)
            while len(self._visited) > _MAX_VISITED:
                self._visited.popitem(last=False)
        return action

    def _check_frame(self, observation: Any) -> np.ndarray:
        frame = np.asarray(observation)
        size = self.network.image_size
        if frame.shape != (size, size, 3) or frame.dtype != np.uint8:
            raise VisionError(
                f"the DQN expects a uint8 frame of shape ({size}, {size}, 3), "
                f"got {frame.dtype} {frame.shape}"
            )
        return frame

    def should_move(self, observation: np.ndarray) -> bool:
        """The move head's decision for ``observation`` (``True``: move)."""
        return self.decide(observation).move


def check_trained_instruments(
    config: DQNConfig | None, model_path: Any, instruments: Any, focus: Any = "midpoint"
) -> None:
    """Refuse to play a model on an env of another instrument count or focus than its training's.

    Args:
        config: The model's stored training config (``None``: a model without
            one, trained on one instrument, as every model before the pair's).
        model_path: The model's file, for the message.
        instruments: The env's instrument count.
        focus: The env's focus.

    Raises:
        ConfigurationError: A model trained on one instrument played on the pair,
            or the other way round, or with another focus.
    """
    trained = (1, "midpoint") if config is None else (config.instruments, config.focus)
    if (instruments, focus) == trained:
        return

    def said(n: Any, f: Any) -> str:
        return "one instrument" if n == 1 else f"two instruments (focus {f!r})"

    def flags(n: Any, f: Any) -> str:
        return (f" --instruments {n}" if n != 1 else "") + (
            f" --focus {f}" if n != 1 and f != "midpoint" else ""
        )

    raise ConfigurationError(
        f"the DQN model {str(model_path)!r} was trained on {said(*trained)}, but the env has "
        f"{said(instruments, focus)}: play it where it was trained (lapctl bench"
        f"{flags(*trained)}), or train one for this env (lapctl train{flags(instruments, focus)})"
    )
