"""The estimator contract shared by the models: parameters, validation, fitted checks."""

from __future__ import annotations

import inspect
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from qlog.models import NotFittedError


class Model:
    """Base of the estimators: scikit-learn's ``get_params`` / ``set_params`` / ``repr``.

    Subclasses store every ``__init__`` argument verbatim under its own name
    and do no work in ``__init__``, so :func:`sklearn.base.clone` works.
    """

    @classmethod
    def _param_names(cls) -> list[str]:
        sig = inspect.signature(cls.__init__)
        return sorted(p.name for p in sig.parameters.values()
                      if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD))

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """Hyperparameters as passed to ``__init__``."""
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> Model:
        """Set hyperparameters by name; returns ``self``."""
        valid = set(self._param_names())
        for name, value in params.items():
            if name not in valid:
                raise ValueError(f"{type(self).__name__} has no parameter {name!r}; valid: {sorted(valid)}")
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"


def check_is_fitted(model: object, attribute: str, what: str = "this method") -> None:
    """Raise :class:`NotFittedError` if ``model`` lacks the fitted ``attribute``."""
    if getattr(model, attribute, None) is None:
        raise NotFittedError(f"this {type(model).__name__} is not fitted yet; call fit before {what}")


def check_X(X: Any, n_features: int | None = None, name: str = "X") -> np.ndarray:
    """Inputs as a finite float64 array (N, d); a 1-D array is one sample per row only if d == 1."""
    X = np.asarray(X, dtype=np.float64)
    if X.ndim != 2:
        raise ValueError(f"{name} must be 2-D (n_samples, n_features), got shape {X.shape}")
    if n_features is not None and X.shape[1] != n_features:
        raise ValueError(f"{name} has {X.shape[1]} features; the model was fitted with {n_features}")
    if not np.all(np.isfinite(X)):
        raise ValueError(f"{name} has non-finite values")
    return X


def check_Xy(X: Any, y: Any) -> tuple[np.ndarray, np.ndarray]:
    """Validated ``X`` (N, d) and ``y`` (N,) or (N, k), both float64 and finite."""
    X = check_X(X)
    y = np.asarray(y, dtype=np.float64)
    if y.ndim not in (1, 2) or y.shape[0] != X.shape[0]:
        raise ValueError(f"y must have shape ({X.shape[0]},) or ({X.shape[0]}, k), got {y.shape}")
    if X.shape[0] == 0:
        raise ValueError("X and y are empty")
    if not np.all(np.isfinite(y)):
        raise ValueError("y has non-finite values")
    return X, y


def cholesky_lower(A: np.ndarray, what: str = "the regularised Gram matrix") -> np.ndarray:
    """Lower Cholesky factor ``L`` (L L^T = A); ``ValueError`` if ``A`` is not positive definite."""
    try:
        return np.linalg.cholesky(A)
    except np.linalg.LinAlgError as e:
        raise ValueError(f"{what} is not positive definite; increase the regularisation") from e


@contextmanager
def single_threaded_blas(enabled: bool = True) -> Iterator[None]:
    """Run BLAS on one thread inside loops of moderate products (a no-op without threadpoolctl).

    OpenBLAS threads spin-wait: on a busy machine a loop of 100 x 50,000 products
    ran 10-30x slower on two threads than on one (benchmarks/bench_fit.py). Entering
    costs about 1 ms, so callers pass ``enabled=False`` for a single small product.
    """
    if not enabled:
        yield
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(1, user_api="blas"):
        yield
