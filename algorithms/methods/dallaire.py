"""``dallaire`` (Dallaire et al. 2009): filtered MAP prediction, filtered execution.

Prediction: the GP posterior mean's point trajectory ``m_{t+1} = E f([m_t; pi(m_t)])`` with
point costs ``c(m_t)`` (deterministic: no model uncertainty, no distribution over beliefs).
Execution: the Bayes filter, the policy on ``m_{t|t}``.
"""

from algorithms.controllers import FILTERED
from algorithms.methods import Method, register_method
from algorithms.methods.predictions import maximum_a_posteriori

METHOD = register_method(Method(
    name="dallaire",
    predict=maximum_a_posteriori,
    controller=FILTERED,
    summary="Dallaire et al. 2009: filtered MAP prediction, filtered execution",
))
