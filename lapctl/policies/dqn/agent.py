"""One step of Algorithm 1: ε-greedy acting, the TD update and the target copy.

The update minimises the (Double) DQN n-step TD error plus ``move_loss_weight``
times the move head's cross-entropy (docs: *The learned controller*). With
``augment_shift`` the update's observations and next observations are each
randomly shifted first (:mod:`lapctl.policies.dqn.augment`, DrQ). With
demonstrations (``demo_episodes``) the first ``n_demo`` transitions of a batch
are the demonstrator's, and they add ``demo_loss_weight`` times DQfD's
large-margin loss (:func:`large_margin_loss`); TD applies to them too. With
expert labels (``expert_label_weight``) the other transitions whose first state
carries the expert's action (``ReplayBatch.expert_actions >= 0``) add
``expert_label_weight`` times the same loss, towards that action.
"""

from __future__ import annotations

import copy
import math
import os
import sys
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812

from lapctl._validation import check_int
from lapctl.errors import CheckpointError, ConfigurationError
from lapctl.policies.dqn.augment import random_shift
from lapctl.policies.dqn.config import DQNConfig
from lapctl.policies.dqn.network import NetworkOutput, QMoveNetwork
from lapctl.policies.dqn.replay import ReplayBatch

__all__ = [
    "DQNAgent",
    "UpdateStats",
    "large_margin_loss",
    "resolve_device",
    "bf16_is_native",
    "warn_if_bf16_emulated",
]


@dataclass(frozen=True)
class UpdateStats:
    """Figures of one gradient update.

    Attributes:
        loss: Total loss (TD loss + weighted move loss).
        td_loss: TD loss (squared or Huber).
        move_loss: Cross-entropy of the move head.
        mean_q: Mean Q value of the taken actions.
        move_accuracy: Share of the batch whose move decision matches its label.
        target_synced: Whether the target network was copied after this update.
        feature_loss: Squared error of the feature head (NaN without one, or
            when the batch has no known features).
        demo_loss: The large-margin loss on the batch's demonstrations (NaN
            without any).
        demo_agreement: Share of the batch's demonstrations whose greedy
            action is the demonstrator's (NaN without any).
        expert_loss: The large-margin loss on the batch's agent transitions
            that carry an expert label (NaN with ``expert_label_weight`` 0 or
            without any such transition).
        expert_agreement: Share of those whose greedy action is the label (NaN
            likewise).
    """

    loss: float
    td_loss: float
    move_loss: float
    mean_q: float
    move_accuracy: float
    target_synced: bool
    feature_loss: float = math.nan
    demo_loss: float = math.nan
    demo_agreement: float = math.nan
    expert_loss: float = math.nan
    expert_agreement: float = math.nan


def large_margin_loss(
    q: torch.Tensor, expert_actions: torch.Tensor, margin: float
) -> tuple[torch.Tensor, torch.Tensor]:
    r"""DQfD's large-margin loss (Hester et al., 2018, Eq. 2) and the greedy agreement.

    .. math::

        J_E = \frac{1}{B} \sum_{b} \Big[ \max_a \big( Q(s_b, a) + l\,[a \ne a_{E,b}] \big)
              - Q(s_b, a_{E,b}) \Big]

    It is 0 where the demonstrator's action ``a_E`` beats every other by at
    least ``margin`` (``l``), and positive otherwise.

    Args:
        q: Q values ``(B, n_actions)``.
        expert_actions: The demonstrator's actions ``(B,)`` (int64).
        margin: ``l`` (Q units).

    Returns:
        The loss (a scalar with gradient) and the share of rows whose greedy
        action is ``a_E`` (no gradient).

    >>> q = torch.tensor([[1.0, 0.5], [0.0, 2.0]])
    >>> loss, agree = large_margin_loss(q, torch.tensor([0, 0]), 0.8)
    >>> round(float(loss), 3), float(agree)  # row 0: 1.3 - 1.0; row 1: 2.8 - 0.0
    (1.55, 0.5)
    """
    a = expert_actions[:, None]
    penalty = torch.full_like(q, float(margin)).scatter(1, a, 0.0)
    loss = ((q + penalty).max(1).values - q.gather(1, a)[:, 0]).mean()
    agreement = (q.detach().argmax(1) == expert_actions).float().mean()
    return loss, agreement


def resolve_device(device: str | torch.device) -> torch.device:
    """Return ``device`` as a ``torch.device``; ``"cuda"`` must be available.

    Raises:
        ConfigurationError: For an unknown device or CUDA that is not there.
    """
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise ConfigurationError(f"unknown device {device!r}; allowed: cpu, cuda") from exc
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigurationError("device 'cuda' was asked for but torch sees no CUDA GPU")
    if dev.type not in ("cpu", "cuda"):
        raise ConfigurationError(f"unsupported device {device!r}; allowed: cpu, cuda")
    return dev


def bf16_is_native(device: str | torch.device = "cpu") -> bool:
    """Whether ``device`` runs bfloat16 arithmetic in hardware.

    On a CPU: AVX-512 BF16 or AMX (``torch.cpu``'s own tests, with oneDNN's
    where this torch lacks one); other CPUs emulate it, several times slower
    than float32. On CUDA: ``torch.cuda.is_bf16_supported`` without emulation.

    >>> isinstance(bf16_is_native("cpu"), bool)
    True
    """
    dev = resolve_device(device)
    if dev.type == "cuda":
        try:
            return bool(torch.cuda.is_bf16_supported(including_emulation=False))
        except TypeError:  # a torch without the argument
            return bool(torch.cuda.is_bf16_supported())
    found = [getattr(torch.cpu, n, None) for n in _CPU_BF16_CHECKS]
    checks = [c for c in found if c is not None]
    if len(checks) < len(found):
        # an older torch: oneDNN's test also says yes on AVX-512 without BF16, so a
        # torch.cpu test that exists decides with it
        try:
            onednn = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):  # nor oneDNN
            return False
        return onednn and (not checks or any(bool(c()) for c in checks))
    return any(bool(c()) for c in checks)


#: ``torch.cpu`` tests of the instruction sets that do bfloat16 in hardware.
_CPU_BF16_CHECKS = ("_is_avx512_bf16_supported", "_is_amx_tile_supported")

_PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _caller_stacklevel() -> int:
    """``warnings.warn``'s stacklevel of the first frame outside lapctl (seen from the caller)."""
    level = 1
    frame = sys._getframe(1)
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(
        _PACKAGE_DIR + os.sep
    ):
        frame = frame.f_back  # type: ignore[assignment]
        level += 1
    return level


def warn_if_bf16_emulated(precision: str, device: str | torch.device, what: str) -> None:
    """Warn (``RuntimeWarning``, at the caller's line) when ``"bf16"`` runs emulated on ``device``."""
    if precision == "bf16" and not bf16_is_native(device):
        kind = torch.device(device).type
        units = "AVX-512 BF16 or AMX" if kind == "cpu" else "bfloat16 units (Ampere or later)"
        warnings.warn(
            f"precision='bf16' on a {kind} without native bfloat16 (no {units}): {what} "
            "runs several times slower than in float32 here; use precision='fp32'",
            RuntimeWarning,
            stacklevel=_caller_stacklevel(),
        )


class DQNAgent:
    """Online and target :class:`QMoveNetwork`, optimiser and the update rule.

    Args:
        config: Hyperparameters (optimiser, loss, Double DQN, n-step, ...).
        device: ``"cpu"`` or ``"cuda"``.

    Raises:
        ConfigurationError: For an unavailable device.
    """

    def __init__(self, config: DQNConfig, device: str | torch.device = "cpu") -> None:
        self.config = config
        self.device = resolve_device(device)
        warn_if_bf16_emulated(config.precision, self.device, "training")
        self.online = QMoveNetwork(config.n_actions, config.image_size).to(self.device)
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        self.target.eval()
        #: Auxiliary head regressing the ground-truth features (training only;
        #: ``None`` unless ``config.feature_loss_weight > 0``).
        self.feature_head: torch.nn.Linear | None = None
        params = list(self.online.parameters())
        if config.feature_loss_weight > 0:
            self.feature_head = torch.nn.Linear(self.online.feature_dim, 3).to(self.device)
            params += list(self.feature_head.parameters())
        self.optimizer: torch.optim.Optimizer
        if config.optimizer == "adam":
            self.optimizer = torch.optim.Adam(params, lr=config.learning_rate)
        else:
            self.optimizer = torch.optim.RMSprop(params, lr=config.learning_rate)
        self.updates = 0
        self._last_feature_loss = math.nan
        self._last_demo = (math.nan, math.nan)
        self._last_expert = (math.nan, math.nan)

    @property
    def n_actions(self) -> int:
        """Number of discrete actions."""
        return self.online.n_actions

    def _to_device(self, frames: np.ndarray) -> torch.Tensor:
        # uint8 all the way to the device; the network normalises
        return torch.from_numpy(frames).to(self.device, non_blocking=True)

    @torch.no_grad()
    def q_values(self, frame: np.ndarray) -> np.ndarray:
        """Q values of one uint8 frame ``(H, W, 3)`` as a float64 vector."""
        x = self._to_device(np.ascontiguousarray(frame)[None])
        return self.online.q_values(x)[0].double().cpu().numpy()

    def act(self, frame: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
        """ε-greedy action: random with probability ``epsilon``, else greedy."""
        if rng.random() < epsilon:
            return int(rng.integers(self.n_actions))
        return int(np.argmax(self.q_values(frame)))

    def td_loss(self, batch: ReplayBatch) -> torch.Tensor:
        """TD loss of ``batch`` under the current networks (no update)."""
        with torch.no_grad():
            return self._losses(batch)[1]

    @torch.no_grad()
    def td_targets(self, batch: ReplayBatch) -> torch.Tensor:
        """Bootstrapped targets ``y`` of ``batch`` (see the module docstring), ``(B,)``."""
        with self._autocast():
            y = self._targets(batch, self._to_device(batch.next_observations))[0]
        return y.float()

    def _autocast(self) -> torch.autocast:
        """bfloat16 mixed precision of the update's network passes (``precision="bf16"``)."""
        return torch.autocast(
            self.device.type, dtype=torch.bfloat16, enabled=self.config.precision == "bf16"
        )

    @torch.no_grad()
    def _targets(
        self, batch: ReplayBatch, nxt: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """TD targets and, with Double DQN, the online trunk's features of the next frames.

        Without Double DQN the target network alone gives the bootstrap (the
        online features of the next frames, which the move head learns from,
        are then computed by the caller).
        """
        returns = torch.from_numpy(batch.returns).to(self.device)
        discounts = torch.from_numpy(batch.discounts).to(self.device)
        q_next_target = self.target.q_values(nxt).float()
        z_next = None
        if self.config.double_dqn:
            z_next = self.online.features(nxt)
            best = self.online.q_head(z_next).argmax(1, keepdim=True)
        else:
            best = q_next_target.argmax(1, keepdim=True)
        return returns + discounts * q_next_target.gather(1, best)[:, 0], z_next

    def _losses(
        self, batch: ReplayBatch, augment: bool = False, n_demo: int = 0
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        cfg = self.config
        obs = self._to_device(batch.observations)
        nxt = self._to_device(batch.next_observations)
        if augment and cfg.augment_shift > 0:  # DrQ: independent shifts of obs and next obs
            obs = random_shift(obs, cfg.augment_shift)
            nxt = random_shift(nxt, cfg.augment_shift)
        actions = torch.from_numpy(batch.actions).to(self.device)
        labels = torch.from_numpy(batch.move_labels).to(self.device)
        with self._autocast():
            z = self.online.features(obs)
            out = NetworkOutput(self.online.q_head(z), self.online.move_head(z))
            feature_pred = None if self.feature_head is None else self.feature_head(z)
            y, z_next = self._targets(batch, nxt)
            next_logits = None
            if cfg.move_loss_weight > 0:  # else the next frames need no online pass
                if z_next is None:
                    with torch.no_grad():
                        z_next = self.online.features(nxt)
                next_logits = self.online.move_head(z_next)
        q_taken = out.q.float().gather(1, actions[:, None])[:, 0]
        y = y.float()
        if cfg.loss == "huber":
            per = F.smooth_l1_loss(q_taken, y, reduction="none")
        else:
            per = F.mse_loss(q_taken, y, reduction="none")
        td = per.mean()
        # the move head also learns on every next frame (no gradient into the trunk):
        # final frames, recovery's only "no move" examples, are only next observations
        if next_logits is not None:
            next_labels = torch.from_numpy(batch.next_move_labels).to(self.device)
            logits = torch.cat([out.move_logits.float(), next_logits.float()])
            all_labels = torch.cat([labels, next_labels])
        else:  # untrained move head: its loss and accuracy on the first frames, for the log
            logits, all_labels = out.move_logits.float(), labels
        move = F.cross_entropy(logits, all_labels)
        total = td + cfg.move_loss_weight * move if cfg.move_loss_weight > 0 else td
        self._last_feature_loss = math.nan
        if feature_pred is not None:
            target = torch.from_numpy(batch.features).to(self.device)
            known = torch.isfinite(target)
            if bool(known.any()):
                err = (feature_pred.float() - torch.nan_to_num(target)) ** 2
                feature_loss = err[known].mean()
                total = total + cfg.feature_loss_weight * feature_loss
                self._last_feature_loss = float(feature_loss.detach())
        self._last_demo = (math.nan, math.nan)
        if n_demo > 0:  # DQfD: the batch's first n_demo transitions are the demonstrator's
            demo_loss, agreement = large_margin_loss(
                out.q.float()[:n_demo], actions[:n_demo], cfg.demo_margin
            )
            total = total + cfg.demo_loss_weight * demo_loss
            self._last_demo = (float(demo_loss.detach()), float(agreement))
        self._last_expert = (math.nan, math.nan)
        if cfg.expert_label_weight > 0:  # the agent's own states that carry the expert's action
            experts = torch.from_numpy(batch.expert_actions[n_demo:]).to(self.device)
            labelled = experts >= 0
            if bool(labelled.any()):
                expert_loss, agreement = large_margin_loss(
                    out.q.float()[n_demo:][labelled], experts[labelled], cfg.demo_margin
                )
                total = total + cfg.expert_label_weight * expert_loss
                self._last_expert = (float(expert_loss.detach()), float(agreement))
        move_acc = (logits.argmax(1) == all_labels).float().mean()
        return total, td, move, q_taken.mean(), move_acc

    def update(self, batch: ReplayBatch, n_demo: int = 0) -> UpdateStats:
        """One gradient step on ``batch``; copies the target when it is due.

        With ``config.augment_shift`` the batch's frames are shifted first (the
        offsets drawn from torch's global CPU generator); :meth:`td_loss` and
        :meth:`td_targets` never shift. The first ``n_demo`` transitions are
        demonstrations: they add the large-margin loss (module docstring), as
        do, with ``config.expert_label_weight``, the others' expert labels.

        Raises:
            ConfigurationError: ``n_demo`` outside ``[0, len(batch)]``.
        """
        n_demo = check_int(n_demo, "n_demo", 0, len(batch))
        self.online.train()
        total, td, move, mean_q, move_acc = self._losses(batch, augment=True, n_demo=n_demo)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        max_norm = self.config.max_grad_norm
        torch.nn.utils.clip_grad_norm_(
            self.online.parameters(), max_norm if max_norm is not None else float("inf")
        )
        self.optimizer.step()
        self.updates += 1
        synced = self.updates % self.config.target_update_every == 0
        if synced:
            self.sync_target()
        return UpdateStats(
            loss=float(total.detach()),
            td_loss=float(td.detach()),
            move_loss=float(move.detach()),
            mean_q=float(mean_q.detach()),
            move_accuracy=float(move_acc),
            target_synced=synced,
            feature_loss=self._last_feature_loss,
            demo_loss=self._last_demo[0],
            demo_agreement=self._last_demo[1],
            expert_loss=self._last_expert[0],
            expert_agreement=self._last_expert[1],
        )

    def sync_target(self) -> None:
        """Copy the online network's weights into the target network."""
        self.target.load_state_dict(self.online.state_dict())

    def state_dict(self) -> dict[str, Any]:
        """Weights of both networks, the optimiser state and the update counter."""
        state = {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "updates": self.updates,
        }
        if self.feature_head is not None:
            state["feature_head"] = self.feature_head.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict`.

        Raises:
            CheckpointError: When the weights are of another architecture or
                the state is incomplete.
        """
        try:
            self.online.load_state_dict(state["online"])
            self.target.load_state_dict(state["target"])
            if self.feature_head is not None:
                self.feature_head.load_state_dict(state["feature_head"])
            self.optimizer.load_state_dict(state["optimizer"])
            # the saved state carries the learning rate it ran with; this agent's
            # config decides (a resume may lower it to fine-tune)
            for group in self.optimizer.param_groups:
                group["lr"] = self.config.learning_rate
            self.updates = int(state["updates"])
        except (KeyError, RuntimeError, ValueError, TypeError) as exc:
            raise CheckpointError(f"agent state does not fit this network: {exc}") from exc
