"""Robots behind a network protocol: the actor drives a real arm (or a simulator) it does not host.

``gcr robot serve`` runs a :class:`RobotServer` in front of a :class:`RobotBackend` (a real arm,
see ``real_arm_template.py``, or :class:`SimBackend` for any gcr task); :class:`RobotEnv` is the
gymnasium env on the other end, with the spaces and ``info`` of ``gcr.envs.make``. Setting
``env.robot`` in a train config makes the actor use it (:func:`make_env`).

One machine, a simulated arm through the protocol::

    gcr robot serve --sim pick_cube --image-size 48 --cameras front &
    gcr train --task pick_cube --cpu --image-size 48 --demos D.hdf5 --set env.robot=tcp://127.0.0.1:5710
    gcr robot estop tcp://127.0.0.1:5710      # the arm halts, the actor waits ...
    gcr robot resume tcp://127.0.0.1:5710     # ... and goes on where it was

A real arm on the robot PC: fill in ``real_arm_template.py`` and serve it with
``--backend my_arm:MyArm --bind tcp://0.0.0.0:5710 --keys DIR`` (CURVE off loopback).
Camera drivers for such a backend (OpenCV, RealSense, a video file) are in ``gcr.robots.cameras``.
"""

from gcr.robots.backend import RobotBackend, SimBackend
from gcr.robots.client import RobotClient, RobotClientConfig, RobotEnv, make_env, robot_dims
from gcr.robots.protocol import (
    DEFAULT_ADDRESS,
    EStopped,
    RobotError,
    RobotSpec,
    RobotUnreachable,
    SafetyFilter,
    SafetyLimits,
)
from gcr.robots.server import RobotServer, ServerConfig

__all__ = [
    "DEFAULT_ADDRESS",
    "EStopped",
    "RobotBackend",
    "RobotClient",
    "RobotClientConfig",
    "RobotEnv",
    "RobotError",
    "RobotServer",
    "RobotSpec",
    "RobotUnreachable",
    "SafetyFilter",
    "SafetyLimits",
    "ServerConfig",
    "SimBackend",
    "make_env",
    "robot_dims",
]
