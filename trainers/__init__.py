"""Trainers: SAC for either seat (or both), the paper's protocols as data, and checkpoints."""

from trainers.checkpoint import CheckpointError, load_checkpoint, load_trainer, save_checkpoint
from trainers.config import SACConfig
from trainers.learner import SACLearner
from trainers.protocol import Protocol, ProtocolError, load_protocol
from trainers.runner import ProtocolRun
from trainers.sac import SACTrainer

__all__ = [
    "CheckpointError",
    "Protocol",
    "ProtocolError",
    "ProtocolRun",
    "SACConfig",
    "SACLearner",
    "SACTrainer",
    "load_checkpoint",
    "load_protocol",
    "load_trainer",
    "save_checkpoint",
]
