"""The "not fitted yet" error of the agents that raised RuntimeError (imports scikit-learn, so it
is imported only when such an error is raised, by :func:`iocgym.agents._params.not_fitted`)."""

from sklearn.exceptions import NotFittedError


class NotFittedRuntimeError(NotFittedError, RuntimeError):
    """``sklearn.exceptions.NotFittedError`` that is also a RuntimeError (backwards compatible)."""
