"""Robot targets behind one interface (:class:`~edgeflow.control.robots.base.Robot`), by name.

- ``sim``: the ALOHA bimanual simulator (``edgeflow.sim``, gym-aloha's MuJoCo models), default.
- ``so101``: a bimanual SO-101 follower pair through LeRobot's own ``BiSOFollower``; needs the
  hardware and LeRobot, imported only when the target is built (see ``so101.py``).
"""

from edgeflow.control.robots.base import (
    ROBOTS,
    ActResult,
    CameraStaleError,
    Robot,
    RobotError,
    RobotObservation,
    make_robot,
    now_s,
)


def _sim(task, options):
    from edgeflow.control.robots.sim import SimRobot

    return SimRobot.from_options(task, options)


def _so101(task, options):
    from edgeflow.control.robots.so101 import SO101Robot

    return SO101Robot.from_options(task, options)


ROBOTS.add("sim", _sim)
ROBOTS.add("so101", _so101)

__all__ = [
    "ROBOTS",
    "ActResult",
    "CameraStaleError",
    "Robot",
    "RobotError",
    "RobotObservation",
    "make_robot",
    "now_s",
]
