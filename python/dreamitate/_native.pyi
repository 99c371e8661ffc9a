"""Type stubs of the native module (crates/python)."""

from os import PathLike
from pathlib import Path
from typing import Any, Callable, Literal, Mapping, Optional, Sequence, TypedDict, Union

import numpy as np
import numpy.typing as npt

__version__: str
#: Names of the simulated tasks, e.g. ``"block-on-block"``.
TASKS: list[str]

_Path = Union[str, PathLike[str]]

class DreamitateError(Exception):
    """An error reported by the Rust crates, with their message."""

class FrameArrays(TypedDict):
    rgb: npt.NDArray[np.uint8]
    depth: npt.NDArray[np.float32]
    instance: Optional[npt.NDArray[np.uint16]]

class FrameTimes(TypedDict):
    time: npt.NDArray[np.float64]
    step: npt.NDArray[np.int64]

class RobotStates(TypedDict):
    time: npt.NDArray[np.float64]
    joints: npt.NDArray[np.float64]
    ee_pose: npt.NDArray[np.float64]
    gripper: npt.NDArray[np.float64]
    grasping: npt.NDArray[np.bool_]

class Observation(TypedDict):
    rgb: npt.NDArray[np.uint8]
    depth: npt.NDArray[np.float32]
    robot_state: npt.NDArray[np.float32]

class Verdict(TypedDict):
    success: bool
    detail: str

class Episode:
    """A recorded RGB-D episode (simulated or real); frames are read on demand."""

    @staticmethod
    def open(path: _Path) -> Episode: ...
    @staticmethod
    def write(
        path: _Path,
        rgb: npt.NDArray[np.uint8],
        depth: npt.NDArray[np.float32],
        intrinsics: npt.NDArray[np.float64],
        *,
        camera_pose: Optional[npt.NDArray[np.float64]] = None,
        task: str,
        labels: Sequence[str],
        depth_scale: float = 0.001,
        frame_rate_hz: float = 2.0,
        control_rate_hz: float = 2.0,
        frame_times: Optional[npt.NDArray[np.float64]] = None,
        frame_steps: Optional[npt.NDArray[np.int64]] = None,
        ee_pose: Optional[npt.NDArray[np.float64]] = None,
        joints: Optional[npt.NDArray[np.float64]] = None,
        gripper: Optional[npt.NDArray[np.float64]] = None,
        grasping: Optional[npt.NDArray[np.bool_]] = None,
        actions: Optional[npt.NDArray[np.float64]] = None,
        step_times: Optional[npt.NDArray[np.float64]] = None,
        instance: Optional[npt.NDArray[np.uint16]] = None,
        instances: Optional[dict[int, str]] = None,
        success: Optional[bool] = None,
        view_name: str = "default",
        overwrite: bool = False,
    ) -> Episode: ...
    @property
    def path(self) -> str: ...
    @property
    def task(self) -> str: ...
    @property
    def labels(self) -> list[str]: ...
    @property
    def instances(self) -> dict[int, str]: ...
    @property
    def num_frames(self) -> int: ...
    @property
    def num_views(self) -> int: ...
    @property
    def num_steps(self) -> int: ...
    @property
    def control_rate_hz(self) -> float: ...
    @property
    def frame_rate_hz(self) -> float: ...
    @property
    def success(self) -> Optional[bool]: ...
    @property
    def seed(self) -> Optional[int]: ...
    def __len__(self) -> int: ...
    def intrinsics(self, view: int = 0) -> npt.NDArray[np.float64]: ...
    def camera_pose(self, view: int = 0) -> npt.NDArray[np.float64]: ...
    def image_size(self, view: int = 0) -> tuple[int, int]: ...
    def view_name(self, view: int = 0) -> str: ...
    def frame(self, index: int, view: int = 0) -> FrameArrays: ...
    def frames(self, view: int = 0) -> FrameArrays: ...
    def frame_times(self) -> FrameTimes: ...
    def robot_states(self) -> RobotStates: ...
    def actions(self) -> npt.NDArray[np.float64]: ...

def record_demo(
    task: str,
    out: _Path,
    *,
    seed: int = 0,
    views: int = 1,
    width: int = 160,
    height: int = 120,
    camera_only: bool = False,
    overwrite: bool = False,
) -> Episode: ...

class Detection:
    """One task object in one frame."""

    @property
    def label(self) -> str: ...
    @property
    def score(self) -> float: ...
    @property
    def box(self) -> npt.NDArray[np.float32]: ...
    @property
    def mask(self) -> npt.NDArray[np.bool_]: ...

class Detector:
    """A trained instance detector (a model directory)."""

    @staticmethod
    def load(path: _Path, finished_only: bool = False) -> Detector: ...
    @staticmethod
    def untrained(
        labels: Sequence[str], width: int, height: int, seed: int = 0, use_depth: bool = False
    ) -> Detector: ...
    def save(self, path: _Path) -> None: ...
    @property
    def labels(self) -> list[str]: ...
    @property
    def uses_depth(self) -> bool: ...
    @property
    def input_size(self) -> tuple[int, int]: ...
    def __call__(
        self, rgb: npt.NDArray[np.uint8], depth: Optional[npt.NDArray[np.float32]] = None
    ) -> list[Detection]: ...

class _Facts:
    @property
    def task(self) -> str: ...
    @property
    def steps_per_episode(self) -> int: ...
    @property
    def state_dim(self) -> int: ...
    @property
    def image_size(self) -> tuple[int, int]: ...
    def intrinsics(self) -> npt.NDArray[np.float64]: ...
    def camera_pose(self) -> npt.NDArray[np.float64]: ...
    @staticmethod
    def action_limits() -> list[float]: ...

class SimEnv(_Facts):
    """One simulated task seen by the default camera."""

    def __init__(
        self, task: str, width: int = 160, height: int = 120, distractors: Optional[int] = None
    ) -> None: ...
    @staticmethod
    def like_demonstration(episode: Union[_Path, Episode], start_radius: float = 0.1) -> SimEnv:
        """The environment ``learn`` rolls out for the demonstration: its task, scene, camera and
        sensor, start ``n`` placed as the built-in simulator's start ``n``."""
    def arm_state(self) -> ArmStateDict:
        """The arm in the last observation, float64 (what ``Robot.read_state`` returns)."""
    def reset(self, start: int) -> Observation: ...
    def step(
        self, action: Sequence[float]
    ) -> tuple[Observation, list[float], Optional[Verdict]]: ...

class SimVecEnv(_Facts):
    """``num_envs`` copies of one simulated task stepped together on Rust threads."""

    def __init__(
        self,
        task: str,
        num_envs: int,
        width: int = 160,
        height: int = 120,
        distractors: Optional[int] = None,
    ) -> None: ...
    @property
    def num_envs(self) -> int: ...
    def reset(self, starts: Sequence[int]) -> Observation: ...
    def step(
        self, actions: npt.NDArray[np.float64], resets: Sequence[Optional[int]]
    ) -> tuple[Observation, list[bool], list[bool]]: ...

class ArmStateDict(TypedDict):
    ee_position: list[float]
    ee_yaw: float
    gripper: float
    holding: bool
    joints: list[float]

#: ``progress(stage, done, total)``: called on the calling thread as long work advances; an
#: exception it raises (``KeyboardInterrupt`` included) stops the work, leaving no output.
Progress = Callable[[str, int, Optional[int]], Any]
#: An object with ``.path`` (an :class:`Episode`, :class:`ObjectBank`, a training's result) or
#: a path.
_Folder = Union[_Path, Any]

class Background:
    """A simulated background episode and where a person would click on each object."""

    @property
    def episode(self) -> Episode: ...
    @property
    def clicks(self) -> dict[str, tuple[int, int]]: ...

def record_background(
    task: str,
    out: _Path,
    *,
    seed: int = 0,
    placements: int = 4,
    width: int = 160,
    height: int = 120,
    overwrite: bool = False,
) -> Background:
    """Records the camera-only background episode: the empty scene, then ``placements`` frames
    of the objects apart."""

class ObjectBank:
    """Objects cut out of a recording by background subtraction, named."""

    @staticmethod
    def build(
        recording: _Folder,
        out: _Path,
        *,
        clicks: Optional[Mapping[str, tuple[int, int]]] = None,
        labels: Optional[Sequence[str]] = None,
        view: int = 0,
        background_frames: Sequence[int] = (0,),
        frames: Optional[Sequence[int]] = None,
        allow_border: bool = False,
        overwrite: bool = False,
    ) -> ObjectBank:
        """Builds a bank as ``dreamitate bank create`` does (names by clicks, or left to
        right by labels)."""
    @staticmethod
    def load(path: _Path) -> ObjectBank: ...
    @property
    def path(self) -> str: ...
    @property
    def labels(self) -> list[str]: ...
    @property
    def crops(self) -> dict[str, int]:
        """Crops per label (distractors not counted)."""
    @property
    def distractors(self) -> int: ...
    @property
    def naming_overlay(self) -> Optional[str]:
        """The picture of which object got which name."""

class Dataset:
    """A COCO dataset written by :func:`dream`."""

    path: str
    annotations_file: str
    images: int
    annotations: int
    dropped_occluded: int
    labels: list[str]
    width: int
    height: int

def dream(
    bank: _Folder,
    backgrounds: Union[_Folder, Sequence[_Folder]],
    out: _Path,
    *,
    count: int,
    seed: int = 0,
    background_frames: Sequence[int] = (0,),
    view: int = 0,
    resize: bool = False,
    config: Optional[_Path] = None,
    overwrite: bool = False,
    progress: Optional[Progress] = None,
) -> Dataset:
    """Dreams ``count`` images from the bank over the backgrounds into a COCO dataset."""

class States:
    """φ along one view of an episode, one row per frame."""

    @property
    def path(self) -> str: ...
    @property
    def labels(self) -> list[str]: ...
    @property
    def phi(self) -> npt.NDArray[np.float64]:
        """frames × dim."""
    @property
    def blocks(self) -> list[tuple[str, str, int, int]]:
        """``(name, kind, start, stop)`` per block of φ."""
    @property
    def offsets(self) -> npt.NDArray[np.float64]:
        """frames × (objects − 1) × 3 centroid offsets from the anchor (metres)."""
    @property
    def missing(self) -> npt.NDArray[np.bool_]: ...
    @property
    def steps(self) -> npt.NDArray[np.int64]: ...
    def __len__(self) -> int: ...

def states(
    episode: _Folder,
    detector: Union[Detector, Literal["ground-truth"]],
    *,
    embedding: Optional[_Folder] = None,
    view: int = 0,
    min_score: float = 0.5,
    labels: Optional[Sequence[str]] = None,
) -> States:
    """φ on every frame of ``view`` of ``episode``, objects found by ``detector``."""

class Reward:
    """Eq. 1's reward of a trial against a demonstration, per control step."""

    @property
    def per_step(self) -> npt.NDArray[np.float64]: ...
    @property
    def mean(self) -> float: ...
    @property
    def block_sq_dist(self) -> dict[str, npt.NDArray[np.float64]]: ...
    @property
    def trial_missing(self) -> list[list[str]]: ...
    def __len__(self) -> int: ...

def reward(
    demonstration: States,
    trial: States,
    *,
    alpha: float = 10.0,
    beta: float = 0.001,
    gamma: float = 1e-5,
) -> Reward:
    """R = −α·½‖Δ‖² − β·√(‖Δ‖² + γ) per control step, Δ = φ(trial) − φ(demonstration)."""

class DetectorRound:
    """One training round, as its stage's ``stage.json`` records it."""

    name: str  # "detector-bank" (the bank alone) or "detector" (with the clutter)
    path: Path  # the round's model folder
    steps: int  # the step of the checkpoint the folder holds
    planned_steps: int
    cut_short: bool  # max_minutes stopped it at its last checkpoint
    first_loss: float
    last_loss: float
    seconds: float
    backgrounds: int  # images dreamed over: the empty scene + painted-out scenes

class Redream:
    """The re-dreaming loop on the demonstration."""

    path: Path
    rounds: int
    crops: int
    confident_frames_before: Optional[dict[str, int]]
    confident_frames_after: dict[str, int]
    frames: Optional[int]

class DetectorTraining:
    """The pipeline's detector rounds: ``path`` is the detector they end with."""

    path: Path
    labels: list[str]
    rounds: list[DetectorRound]
    holder_crops: int  # distractors that touched a task object (arm, hand)
    clutter_crops: int  # every distractor cut from the demonstration
    clutter_frames: int
    skipped_frames: int
    scenes: int  # painted-out demonstration frames
    redream: Optional[Redream]

def train_detector(
    demo: _Folder,
    background: _Folder,
    bank: _Folder,
    out: _Path,
    *,
    task: Optional[str] = None,
    steps: int = 2400,
    seed: int = 0,
    max_minutes: Optional[float] = None,
    extra_demos: int = 0,
    redream_rounds: int = 0,
    redream_steps: int = 200,
    recipe: Optional[_Path] = None,
    overwrite: bool = False,
    progress: Optional[Progress] = None,
) -> DetectorTraining:
    """The pipeline's detector rounds (bank alone, clutter from ``demo``, the second round,
    optional re-dreaming), as ``dreamitate quickstart`` trains them; stops cleanly on
    Ctrl-C."""

class EmbeddingTraining:
    path: str
    steps: int
    first_loss: float
    final_loss: float
    train_order_accuracy: float
    heldout_order_accuracy: Optional[float]
    tubes: int
    seconds: float

def train_embedding(
    demo: _Folder,
    detector: Detector,
    out: _Path,
    *,
    steps: int = 300,
    seed: int = 0,
    min_score: float = 0.5,
    overwrite: bool = False,
    progress: Optional[Progress] = None,
) -> EmbeddingTraining:
    """Trains the object time-contrastive embedding on the detector's tubes."""

class Iteration:
    iteration: int
    mean_cost: float
    std_cost: float
    successes: int
    rollouts: int
    seconds: float

class LearnResult:
    @property
    def path(self) -> str: ...
    @property
    def iterations(self) -> list[Iteration]: ...
    @property
    def state_dim(self) -> int: ...
    @property
    def horizon(self) -> int: ...
    @property
    def mean_cost(self) -> npt.NDArray[np.float64]: ...

def learn(
    task: str,
    demo: _Folder,
    out: _Path,
    *,
    perception: Literal["detector", "blob", "gt"] = "detector",
    detector: Optional[_Folder] = None,
    embedding: Optional[_Folder] = None,
    iterations: int = 3,
    samples: int = 15,
    seed: int = 0,
    start_radius: float = 0.1,
    fixed_start: bool = False,
    min_score: float = 0.5,
    render: int = 0,
    robot: Optional[Any] = None,
    overwrite: bool = False,
    progress: Optional[Progress] = None,
) -> LearnResult:
    """Learns a controller with PILQR (``dreamitate learn``); ``robot``: a
    :class:`dreamitate.Robot`, a callable making one per rollout, or ``None`` (simulator)."""

class Rollout:
    start: int
    success: bool
    detail: str
    tracked_frames: int

class Evaluation:
    starts: int
    successes: int
    success_rate: float
    rollouts: list[Rollout]

def evaluate(
    run: _Folder,
    *,
    starts: int = 20,
    seed: int = 1,
    robot: Optional[Any] = None,
    progress: Optional[Progress] = None,
) -> Evaluation:
    """Runs the learned controller's mean from held-out starts (``dreamitate evaluate``)."""
