"""dreamitate: teach a robot a manipulation skill from a single RGB-D video.

The package is a thin layer over the Rust crates of the project (the native module
``dreamitate._native``): episodes in and out of NumPy (:class:`Episode`), the simulated
demonstration (:func:`record_demo`), the trained instance detector (:class:`Detector`) and the
simulated tasks as environments (:class:`SimEnv`, :class:`SimVecEnv`, and their Gymnasium
wrappers in :mod:`dreamitate.gym`), the object bank and dreamed datasets
(:func:`record_background`, :class:`ObjectBank`, :func:`dream`), the state φ and the reward of
Eq. 1 for a user's own frames (:func:`states`, :func:`reward`), and the learning stages
(:func:`train_detector`, :func:`train_embedding`, :func:`learn`, :func:`evaluate`) on the
simulator or on a robot written in Python (:class:`Robot`). Long work runs in Rust with the GIL
released; the stages call ``progress(stage, done, total)`` and stop cleanly on Ctrl-C.

Errors reported by the Rust side raise :class:`DreamitateError`; arguments of a wrong shape,
size or value raise :class:`ValueError`, of a wrong dtype :class:`TypeError`; an input that
does not exist :class:`FileNotFoundError` (with its ``filename``), an output that exists
without ``overwrite=True`` :class:`FileExistsError`.
"""

from importlib.util import find_spec as _find_spec

from ._native import (
    TASKS,
    Background,
    Dataset,
    Detection,
    Detector,
    DetectorRound,
    DetectorTraining,
    DreamitateError,
    EmbeddingTraining,
    Episode,
    Evaluation,
    Iteration,
    LearnResult,
    ObjectBank,
    Redream,
    Reward,
    Rollout,
    SimEnv,
    SimVecEnv,
    States,
    __version__,
    dream,
    evaluate,
    learn,
    record_background,
    record_demo,
    reward,
    states,
    train_detector,
    train_embedding,
)
from .robot import Robot, SimEnvRobot

__all__ = [
    "Background",
    "Dataset",
    "Detection",
    "Detector",
    "DetectorRound",
    "DetectorTraining",
    "DreamitateError",
    "EmbeddingTraining",
    "Episode",
    "Evaluation",
    "Iteration",
    "LearnResult",
    "ObjectBank",
    "Redream",
    "Reward",
    "Robot",
    "Rollout",
    "SimEnv",
    "SimEnvRobot",
    "SimVecEnv",
    "States",
    "TASKS",
    "__version__",
    "dream",
    "evaluate",
    "learn",
    "record_background",
    "record_demo",
    "reward",
    "states",
    "train_detector",
    "train_embedding",
]

# With Gymnasium installed, importing the package registers the tasks, so that
# `gymnasium.make("dreamitate/BlockOnBlock-v0")` works after `import dreamitate`.
if _find_spec("gymnasium") is not None:
    from . import gym as _gym  # noqa: F401
