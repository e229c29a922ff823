"""The PyBullet simulator and the Gymnasium environments.

PyBullet is imported only when an environment or scene is built
(``lapctl.sim.envs``, ``lapctl.sim.scene``). The task's vocabulary (task
spec, env ids, scenarios) lives in :mod:`lapctl.task`.
"""

from lapctl.sim.registration import ENV_IDS, register_envs
from lapctl.sim.reward import recover_reward, shaped_reward
from lapctl.task import TaskSpec

__all__ = ["ENV_IDS", "register_envs", "TaskSpec", "recover_reward", "shaped_reward"]
