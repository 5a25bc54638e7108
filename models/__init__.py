"""The paper's learned models, their input pipeline, and the one training function (torch).

>>> from models import EncoderPredictor, KinRegressor, MappingNet, StackingEnsemble
>>> from models import Preset, preset_config, fit_paper_pipeline

The pipeline (sliding windows, the min-max scaler) is in ``models.pipeline``; every network is
trained by ``models.training.train``; checkpoints (safetensors + JSON) by
``models.checkpoint``. See docs/learned-models.md.

Importing this package registers its two saved formats with ``estimators.saving`` (network
checkpoints and composite folders), so that ``estimators.load_predictor`` opens them: the
``estimators`` package may not import this one (docs/architecture.md), this one fills its registry.
"""

from models.checkpoint import load_checkpoint, save_checkpoint
from models.encoder import (
    EncoderConfig,
    EncoderNet,
    EncoderPredictor,
    MultiHeadSelfAttention,
    NormPlacement,
    Pooling,
    fill_missing,
)
from models.ensemble import StackingEnsemble
from models.kin import KinConfig, KinRegressor
from models.mapping import (
    Activation,
    MappingComparison,
    MappingConfig,
    MappingNet,
    MappingScore,
    MeanPose,
    RidgeMapping,
    compare_mappings,
)
from models.multihorizon import MultiHorizonEncoderPredictor, nearest_trained
from models.paper import PaperPipeline, fit_paper_pipeline
from models.pipeline import MinMaxScaler, sliding_windows
from models.presets import ModelKind, Preset, preset_config
from models.training import Device, ScalingMode, TrainConfig, TrainData, TrainResult, train

from estimators.saving import register_format  # isort: skip
from models import checkpoint as _checkpoint, ensemble as _ensemble  # isort: skip

register_format(_checkpoint.FORMAT, _checkpoint.load_network_predictor)
register_format(_ensemble.FORMAT, _ensemble.load_composite)

__all__ = [
    "Activation",
    "Device",
    "EncoderConfig",
    "EncoderNet",
    "EncoderPredictor",
    "KinConfig",
    "KinRegressor",
    "MappingComparison",
    "MappingConfig",
    "MappingNet",
    "MappingScore",
    "MeanPose",
    "MinMaxScaler",
    "ModelKind",
    "MultiHeadSelfAttention",
    "MultiHorizonEncoderPredictor",
    "NormPlacement",
    "PaperPipeline",
    "Pooling",
    "Preset",
    "RidgeMapping",
    "ScalingMode",
    "StackingEnsemble",
    "TrainConfig",
    "TrainData",
    "TrainResult",
    "compare_mappings",
    "fill_missing",
    "fit_paper_pipeline",
    "load_checkpoint",
    "nearest_trained",
    "preset_config",
    "save_checkpoint",
    "sliding_windows",
    "train",
]
