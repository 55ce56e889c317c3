"""Training: typed YAML configs, the HDN + JLN training loop with atomic checkpoints and exact
resume, CSV (and optional TensorBoard) logs. Command line: ``fastervoxelpose train --config FILE``."""

from .checkpointing import latest_checkpoint, load_training_checkpoint, save_training_checkpoint
from .config import TrainingConfig, build_model_config, config_from_dict, load_config
from .loop import Trainer, TrainResult, learning_rate

__all__ = ["TrainingConfig", "load_config", "config_from_dict", "build_model_config", "Trainer", "TrainResult",
           "learning_rate", "save_training_checkpoint", "load_training_checkpoint", "latest_checkpoint"]
