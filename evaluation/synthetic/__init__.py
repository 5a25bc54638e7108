"""The synthetic teleoperation world: the default data of every run (``teleop-intent simulate``).

>>> from evaluation.synthetic import WorldConfig, simulate_dataset
>>> ds = simulate_dataset(WorldConfig(), seed=0, quick=True, workers=1, progress=False)
>>> sorted({s.meta["kind"] for s in ds})
['mapping', 'task']

``WorldConfig.scenario("stress")`` is the world on which the classical filters fall apart (60 fps,
gross marker errors, bursty dropouts, moves that stop dead). See ``world`` for the model,
``config`` for every parameter and the scenarios.
"""

from evaluation.synthetic.config import (
    DEFAULT_OBJECTS,
    DEFAULT_STYLES,
    STRESS_STYLE,
    CameraConfig,
    CorrespondenceConfig,
    GloveConfig,
    LinkConfig,
    ObjectConfig,
    ObjectShape,
    OperatorConfig,
    OperatorStyle,
    RobotConfig,
    Scenario,
    SessionKind,
    StyleConfig,
    VideoCodec,
    WorldConfig,
    config_from_dict,
    config_to_dict,
)
from evaluation.synthetic.world import GENERATOR, WorkerStartError, World, simulate_dataset

__all__ = [
    "DEFAULT_OBJECTS",
    "DEFAULT_STYLES",
    "GENERATOR",
    "STRESS_STYLE",
    "CameraConfig",
    "CorrespondenceConfig",
    "GloveConfig",
    "LinkConfig",
    "ObjectConfig",
    "ObjectShape",
    "OperatorConfig",
    "OperatorStyle",
    "RobotConfig",
    "Scenario",
    "SessionKind",
    "StyleConfig",
    "VideoCodec",
    "WorkerStartError",
    "World",
    "WorldConfig",
    "config_from_dict",
    "config_to_dict",
    "simulate_dataset",
]
