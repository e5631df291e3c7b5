"""``filtered-pilco-belief``: Filtered PILCO whose policy sees the whole belief.

The paper's conclusion names, as future work, a policy that takes the belief's variance as
input and not only its mean. Here the policy is ``u = pi([m_{t|t}; log sqrt(diag V_{t|t})])``
(:class:`~algorithms.core.BeliefPolicy`), so it can act differently when the filter is
uncertain (after lost frames, early in an episode). Prediction: Filtered PILCO's distribution
over beliefs, in which every belief has the covariance ``Vbar_{t|t}`` (the paper's
assumption), so the policy's variance input is deterministic there and its moments are as
exact as for a policy on the mean; what the prediction cannot see is how the covariance of
real beliefs differs between executions. Execution: the Bayes filter, the policy on
``[m_{t|t}; log sd]`` (:data:`~algorithms.controllers.FILTERED_BELIEF`).
"""

from algorithms.controllers import FILTERED_BELIEF
from algorithms.core.policy import BeliefPolicy
from algorithms.methods import Method, register_method
from algorithms.methods.predictions import filtered


def _predict(policy, dynamics, problem):
    return filtered(BeliefPolicy(policy), dynamics, problem)


METHOD = register_method(Method(
    name="filtered-pilco-belief",
    predict=_predict,
    controller=FILTERED_BELIEF,
    summary="Filtered PILCO with the policy on the belief's mean and log standard deviations",
    policy_input="belief",
))
