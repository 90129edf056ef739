"""The learning stage: quadratic-Q learning (Wang, Chan, de La Fortelle 2018, §3.3.4) with torch.

One training loop (:func:`train`) serves online and offline training; what differs is the
:class:`TransitionSource` feeding the replay buffer.
"""

from lcpipe.rl.checkpoint import Checkpoint, load_checkpoint, save_checkpoint
from lcpipe.rl.config import TrainConfig
from lcpipe.rl.diagnostics import discounted_returns, overestimation_report
from lcpipe.rl.policy import ExplorationPolicy, LearnedPolicy
from lcpipe.rl.qnet import QHeads, QNetwork
from lcpipe.rl.replay import Batch, ReplayBuffer
from lcpipe.rl.source import ArraySource, EpisodeRecord, Policy, TransitionSource
from lcpipe.rl.trainer import TrainResult, resume_training, train

__all__ = [
    "ArraySource",
    "Batch",
    "Checkpoint",
    "EpisodeRecord",
    "ExplorationPolicy",
    "LearnedPolicy",
    "Policy",
    "QHeads",
    "QNetwork",
    "ReplayBuffer",
    "TrainConfig",
    "TrainResult",
    "TransitionSource",
    "discounted_returns",
    "load_checkpoint",
    "overestimation_report",
    "resume_training",
    "save_checkpoint",
    "train",
]
