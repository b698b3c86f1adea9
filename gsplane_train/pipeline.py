"""The old name of :mod:`gsplane_train.priors` (priors for a whole dataset and lifting them to 3D), kept so
that scripts importing ``gsplane_train.pipeline`` go on working; nothing lives here."""

from .priors import PriorsResult, compute_priors, write_priors

__all__ = ["PriorsResult", "compute_priors", "write_priors"]
