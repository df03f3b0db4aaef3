"""Feedback rounds: who answers each query (:mod:`.router`), the discriminator's side
(:mod:`.gan`) and the round itself (:mod:`.round`)."""

from gapref.feedback.round import FeedbackLoop
from gapref.feedback.router import DriftDetector, LabelerRouter, RouterConfig, Routing

__all__ = ["DriftDetector", "FeedbackLoop", "LabelerRouter", "RouterConfig", "Routing"]
