"""The exceptions genfilter raises beyond ``ValueError`` for bad input (the package's bottom layer).

Every one names the filter (or model function) and the analysis step in its message, so a failed
run's record says what went wrong where. All derive from :class:`GenfilterError`, so a caller
can catch a failed run without catching programming errors.
"""
from __future__ import annotations

__all__ = ["GenfilterError", "NonFiniteError", "InversionError", "IntegrationError", "DivergenceError", "ModelOutputError",
           "ExtrapolationWarning", "PosteriorWarning"]


class GenfilterError(Exception):
    """Base of the run-time failures of a filter or a model (not of bad arguments)."""


class NonFiniteError(GenfilterError, FloatingPointError):
    """Training or transport produced NaN/inf."""


class InversionError(GenfilterError, RuntimeError):
    """A triangular map could not be inverted to the required residual."""


class IntegrationError(GenfilterError, RuntimeError):
    """A step-size-controlled integration did not reach its end within its step budget (a field too
    stiff or too steep for the tolerance): the transport failed, as a diverging one does."""


class DivergenceError(GenfilterError, FloatingPointError):
    """An analysis ensemble left the range of its forecast by far more than a stated multiple of
    the forecast spread: the filter diverged (finite but meaningless values)."""


class ModelOutputError(GenfilterError, ValueError):
    """A model function returned an array of the wrong shape, type or with NaN/inf."""


class ExtrapolationWarning(UserWarning):
    """The realised observation lies outside the range of the simulated observations that a learned
    filter was trained on: its map is then an extrapolation, and some filters barely follow the
    observation there ([Numerics, devices and errors](../../guide/numerics.md#errors))."""


class PosteriorWarning(UserWarning):
    """A scored run has left the reference posterior below the divergence bound: its analysis mean lies
    outside the reference's range, or its error grew several-fold over consecutive steps. The run is
    stored with the message under ``flags``, and aggregate tables mark it."""
