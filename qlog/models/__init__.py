"""Disturbance models: features, Bayesian linear regression, SSGPR and its incremental replay.

The estimators follow scikit-learn's contract: hyperparameters are stored
verbatim by ``__init__``, ``fit`` validates its input and returns ``self``,
fitted attributes end in ``_`` and a model used before ``fit`` raises
:class:`NotFittedError`. Export (:mod:`qlog.export`) reads only fitted
attributes.

==================================  ==========================================================
:class:`FeatureSpec`                named input quantities -> column order, units, normalisation
:func:`build_inputs`                plain arrays -> design matrix ``X`` (N, d) and column names
:class:`SufficientStats`            Phi^T Phi, Phi^T y, y^T y, n; chunked, additive across flights
:class:`BayesianLinearRegression`   ridge / Bayesian linear regression, thesis (2.93)
:class:`SparseSpectrumGP`           SSGPR, thesis (2.98), (4.65)-(4.67), Lazaro-Gredilla et al. 2010
:class:`IncrementalSSGPR`           ISSGPR replay: rank-one Cholesky updates and window downdates
==================================  ==========================================================
"""

from __future__ import annotations


class NotFittedError(ValueError, AttributeError):
    """A model was used before ``fit`` (same bases as scikit-learn's ``NotFittedError``)."""


from qlog.models.features import QUANTITIES, Column, FeatureSpec, build_inputs
from qlog.models.incremental import IncrementalLeastSquares, IncrementalSSGPR
from qlog.models.ridge import BayesianLinearRegression
from qlog.models.ssgpr import SparseSpectrumGP
from qlog.models.stats import SufficientStats, accumulate_stats

__all__ = [
    "QUANTITIES", "BayesianLinearRegression", "Column", "FeatureSpec", "IncrementalLeastSquares",
    "IncrementalSSGPR", "NotFittedError", "SparseSpectrumGP", "SufficientStats", "accumulate_stats",
    "build_inputs",
]
