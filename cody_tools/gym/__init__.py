"""The toolkit's tasks and encoders for any library that speaks Gymnasium.

Importing this package registers every task of ``cody_tools.envs.TASKS`` with Gymnasium as
``cody/<task>-v0`` (Gymnasium's convention: registration on import); ``import cody_tools``
alone never imports Gymnasium.

    import gymnasium, cody_tools.gym
    env = gymnasium.make("cody/cartpole-swingup-v0")                  # Box(0, 255, (9, 84, 84), uint8)
    env = cody_tools.gym.EncodedObservation(env, "checkpoints/cartpole-balance-cody")  # (50,) float32

Rendering goes through MuJoCo: set ``MUJOCO_GL=egl`` (headless) before making an env.
"""

from .encoded import EncodedObservation, EncodedVectorObservation, check_fit, resolve_encoder
from .env import CodyEnv
from .registry import NAMESPACE, env_id, make, register_tasks, registered_ids, task_of
from .returns import episode_returns

__all__ = [
    "NAMESPACE", "CodyEnv", "EncodedObservation", "EncodedVectorObservation", "check_fit", "env_id",
    "episode_returns", "make", "register_tasks", "registered_ids", "resolve_encoder", "task_of",
]

register_tasks()
