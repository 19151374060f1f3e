"""Trainers: SAC for either seat (or both), the paper's protocols as data, and checkpoints.

- ``SACConfig``: every hyperparameter of the learner, each documented with its source; ``LEARNERS`` and
  ``named_config``: the named learners (``paper``, ``robust``);
- ``SACLearner``: the networks, the loss, the optimiser and the replay buffer (TorchRL);
- ``SACTrainer``: a learning partner for one seat, built on a ``SACLearner``;
- ``Protocol`` (``load_protocol``, ``ProtocolError``): a training protocol of the paper as data
  (``trainers/protocols/*.toml``); ``ProtocolRun``: playing one, resumably, in a ``trainers.run_folder.RunFolder``;
  ``RunHooks``: what a run calls as it plays;
- ``save_checkpoint``, ``load_checkpoint``, ``load_trainer`` (``CheckpointError``): a trainer on disk;
- ``trainers.diagnostics``: what a learner does (``probe``) and the signatures of collapse (``CollapseWatch``).

Every member needs torch, which ``import trainers`` loads.
"""

from trainers.checkpoint import CheckpointError, load_checkpoint, load_trainer, save_checkpoint
from trainers.config import LEARNERS, SACConfig, named_config
from trainers.learner import SACLearner
from trainers.protocol import Protocol, ProtocolError, load_protocol
from trainers.runner import ProtocolRun, RunHooks
from trainers.sac import SACTrainer

__all__ = [
    "LEARNERS",
    "CheckpointError",
    "Protocol",
    "ProtocolError",
    "ProtocolRun",
    "RunHooks",
    "SACConfig",
    "SACLearner",
    "SACTrainer",
    "load_checkpoint",
    "load_protocol",
    "load_trainer",
    "named_config",
    "save_checkpoint",
]
