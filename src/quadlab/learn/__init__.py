"""Learning controllers with quadlab's own compiled batches: :mod:`.pidnn` trains the
network of ``pid-nn`` (:mod:`quadlab.controllers.pidnn`) with a seeded evolution strategy
over batches of randomised flights (numpy only, no deep-learning framework).
"""

from .pidnn import TrainResult, TrainSettings, evaluate, train_pidnn, training_flights

__all__ = ["TrainSettings", "TrainResult", "train_pidnn", "training_flights", "evaluate"]
