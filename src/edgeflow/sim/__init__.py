"""The ALOHA bimanual simulator (gym-aloha's MuJoCo models), rendered only where it is recorded.

- :func:`make_sim_env` builds a :class:`SimEnv` for a :class:`~edgeflow.core.sections.TaskConfig`
  (joint-space tasks ``AlohaTransferCube-v0`` and ``AlohaInsertion-v0``), rendering only the task's
  cameras, at its image size and the :class:`RenderConfig`'s quality, stepping at ``record_fps``.
- :func:`edgeflow.sim.expert.scripted_episode` is the scripted expert (ACT's recipe): plan in
  end-effector space, roll out open loop, replay the joints in the joint-space env.

MuJoCo is imported only when an env is built, so importing this package is cheap.
"""

from edgeflow.sim.config import RenderConfig

__all__ = ["RenderConfig", "SimEnv", "make_sim_env", "sim_task_spec"]


def __getattr__(name: str):  # lazy: keep `import edgeflow.sim` free of MuJoCo
    if name in ("SimEnv", "make_sim_env"):
        from edgeflow.sim import env

        return getattr(env, name)
    if name == "sim_task_spec":
        from edgeflow.sim.tasks import sim_task_spec

        return sim_task_spec
    raise AttributeError(f"module 'edgeflow.sim' has no attribute {name!r}")
