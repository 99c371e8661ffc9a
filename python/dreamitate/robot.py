"""The robot interface of :func:`dreamitate.learn` and :func:`dreamitate.evaluate`.

A robot driven from Python implements :class:`Robot` (a :class:`typing.Protocol`: no base class
to inherit, only the methods) and is handed to ``learn(..., robot=arm)``; the Rust imitation
loop then calls it exactly where it calls the simulator (``dreamitate_imitate::robot::Robot``):
reset to a start, read the cameras and the arm, apply one Cartesian step, repeat, and ask for
the success verdict at the end (recorded next to the learning statistics, never learned from).

:class:`SimEnvRobot` is the protocol implemented over :class:`dreamitate.SimEnv`: a template
for a real arm's driver, and the check (``tests/test_learning.py``) that a Python robot runs
the same loop as the built-in simulator.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Protocol, TypedDict, Union, runtime_checkable

import numpy as np
import numpy.typing as npt

from ._native import SimEnv

__all__ = ["ArmState", "CameraFrame", "Robot", "RobotVerdict", "SimEnvRobot"]


class ArmState(TypedDict):
    """What ``read_state`` returns: the arm's proprioception."""

    #: Tool centre point in the world frame (metres), 3 numbers.
    ee_position: List[float]
    #: Rotation of the downward-pointing tool about the vertical (radians).
    ee_yaw: float
    #: Finger gap (metres).
    gripper: float
    #: Whether the gripper holds an object.
    holding: bool
    #: Joint positions (radians); may be empty.
    joints: List[float]


class CameraFrame(TypedDict, total=False):
    """What ``read_camera`` returns per camera (a dict, or a list of them for several)."""

    #: H×W×3 uint8 colour image.
    rgb: npt.NDArray[np.uint8]
    #: H×W float32 depth in metres registered to ``rgb`` (0 = no reading).
    depth: npt.NDArray[np.float32]
    #: 3×3 camera matrix K (float64, no skew).
    intrinsics: npt.NDArray[np.float64]
    #: 4×4 ``world_from_camera`` pose (float64, rigid).
    camera_pose: npt.NDArray[np.float64]
    #: Optional H×W uint16 instance ids, only where the sensor really segments (a simulator);
    #: with ``instance_labels`` (id → label). Needed by ``perception="gt"`` only.
    instance: npt.NDArray[np.uint16]
    instance_labels: Dict[int, str]


class RobotVerdict(TypedDict):
    """What ``verdict`` returns once an episode is over."""

    success: bool
    detail: str


@runtime_checkable
class Robot(Protocol):
    """A manipulator with calibrated RGB-D cameras that runs one episode at a time.

    Required: :meth:`reset`, :meth:`apply_action`, :meth:`read_state`, :meth:`read_camera`.
    Optional (looked up by name): ``grasp()`` and ``release()`` (close / open the gripper; the
    loop releases at the demonstration's release step) and ``verdict()`` (``None`` until the
    episode is over, then a :class:`RobotVerdict`; without it every rollout counts as failed).

    Handed to ``learn``/``evaluate`` as an object, its rollouts run one after another; handed as
    a zero-argument callable returning a new robot (e.g. the class), each rollout gets its own
    robot and rollouts run in parallel threads. Either way the results are the same, since each
    rollout is seeded by its index. An exception raised by a method stops the run and is raised
    from ``learn``/``evaluate`` unchanged.
    """

    def reset(self, start: int) -> None:
        """Moves the arm home, has the objects placed for start number ``start`` (distinct
        placements within the start region) and grasps the object to carry, so the episode
        begins as the demonstration did."""
        ...

    def apply_action(self, action: npt.NDArray[np.float64]) -> Optional[npt.NDArray[np.float64]]:
        """Moves the tool by ``[dx, dy, dz, dyaw]`` (metres, radians; world frame, gripper down)
        over one control period, clipped to the robot's limits; returns the action as applied
        (or ``None``: as given)."""
        ...

    def read_state(self) -> ArmState:
        """The arm's proprioception now."""
        ...

    def read_camera(self) -> Union[CameraFrame, List[CameraFrame]]:
        """One synchronised RGB-D frame per calibrated camera; the first is the one φ is
        measured in."""
        ...


class SimEnvRobot:
    """:class:`Robot` over a :class:`dreamitate.SimEnv`: the simulator driven from Python.

    Build the environment with :meth:`dreamitate.SimEnv.like_demonstration` so that start
    number ``n`` is the built-in simulator's start ``n`` (same camera, scene and start region).
    """

    def __init__(self, env: SimEnv) -> None:
        self.env = env
        self._obs: Optional[Dict[str, Any]] = None
        self._verdict: Optional[Dict[str, Any]] = None
        #: Number of actions applied since construction (the loop really drove this robot).
        self.actions_applied = 0

    def reset(self, start: int) -> None:
        self._obs = self.env.reset(start)
        self._verdict = None

    def apply_action(self, action: npt.NDArray[np.float64]) -> List[float]:
        self._obs, applied, self._verdict = self.env.step(list(action))
        self.actions_applied += 1
        return applied

    def read_state(self) -> ArmState:
        a = self.env.arm_state()
        return ArmState(
            ee_position=a["ee_position"],
            ee_yaw=a["ee_yaw"],
            gripper=a["gripper"],
            holding=a["holding"],
            joints=a["joints"],
        )

    def read_camera(self) -> CameraFrame:
        if self._obs is None:
            raise RuntimeError("read_camera before reset")
        return CameraFrame(
            rgb=self._obs["rgb"],
            depth=self._obs["depth"],
            intrinsics=self.env.intrinsics(),
            camera_pose=self.env.camera_pose(),
        )

    def verdict(self) -> Optional[RobotVerdict]:
        if self._verdict is None:
            return None
        return RobotVerdict(success=self._verdict["success"], detail=self._verdict["detail"])
