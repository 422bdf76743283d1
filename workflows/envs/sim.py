"""panda-gym's PyBullet, with the per-step calls bound once.

pybullet_utils' BulletClient resolves every attribute through ``__getattr__`` and ``inspect``; at
20 substeps and a dozen queries per control step that is a measurable share of the step. The hot
calls are bound here to the raw pybullet functions with this client's id.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import pybullet
from panda_gym.pybullet import PyBullet


class ScrapeSim(PyBullet):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        cid = self.physics_client._client
        self._step_simulation = partial(pybullet.stepSimulation, physicsClientId=cid)
        self.get_link_state = partial(pybullet.getLinkState, physicsClientId=cid)
        self.get_contact_points = partial(pybullet.getContactPoints, physicsClientId=cid)
        self.get_base_pose = partial(pybullet.getBasePositionAndOrientation, physicsClientId=cid)
        self.get_joint_states = partial(pybullet.getJointStates, physicsClientId=cid)
        self.calculate_ik = partial(pybullet.calculateInverseKinematics, physicsClientId=cid)
        self.calculate_jacobian = partial(pybullet.calculateJacobian, physicsClientId=cid)
        self.motor_control = partial(pybullet.setJointMotorControlArray, physicsClientId=cid)

    def step(self) -> None:
        for _ in range(self.n_substeps):
            self._step_simulation()
