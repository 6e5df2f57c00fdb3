"""``qlog gap``: where the model and the flight disagree, which catalog effect is missing, the fix.

PySINDy's split under qlog's names: :mod:`qlog.effects` is the library of candidate terms
(physically meaningful regressor groups with units), :mod:`qlog.gap.select` the optimizer
(grouped forward selection on a time-blocked split), the fitted vehicle the model.

residuals   measured channels on one time grid (notch, block means, zero-phase low-pass, derivative)
model       nominal model + effects evaluated on the channels (basis signals, exact physics)
fit         the problem, bounded Gauss-Newton fits, HAC intervals, identifiability
select      grouped forward selection and its stopping rule
stats       effective sample size, HAC covariance, held-out score test, Ljung-Box
localise    where / when / under which conditions the residual exceeds the noise floor
openloop    short-horizon open-loop drift
unexplained whiteness of what is left; unnamed SSGPR fallback
report      GapReport and its parts (typed, frozen; ``to_dict()`` is the JSON)
workflow    :func:`analyse_gap` (report + the evidence the figures draw), :func:`run_gap` (the report)
"""

from qlog.gap.report import ChannelGap, EffectResult, GapReport
from qlog.gap.workflow import GapAnalysis, ResidualSeries, analyse_gap, run_gap

__all__ = ["ChannelGap", "EffectResult", "GapAnalysis", "GapReport", "ResidualSeries", "analyse_gap", "run_gap"]
