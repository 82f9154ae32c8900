"""Training: the shared optimisation step (:class:`Trainer`) and offline imitation learning."""

from robopocket_ros.training.errors import TrainingError
from robopocket_ros.training.offline import (
    TrainResult,
    load_config,
    plot_losses,
    train,
    train_data_root,
)
from robopocket_ros.training.trainer import EMA, TrainConfig, Trainer

__all__ = [
    'EMA',
    'TrainConfig',
    'TrainResult',
    'Trainer',
    'TrainingError',
    'load_config',
    'plot_losses',
    'train',
    'train_data_root',
]
