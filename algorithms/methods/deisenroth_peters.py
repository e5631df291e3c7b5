"""``deisenroth-peters`` (Deisenroth & Peters 2012): PILCO's prediction, filtered execution.

The optimised policy is PILCO's (same prediction); during execution a Bayes filter runs and
the policy acts on its mean ``m_{t|t}``: filtering after the fact, unknown to the optimiser.
"""

from algorithms.controllers import FILTERED
from algorithms.methods import Method, register_method
from algorithms.methods.predictions import unfiltered

METHOD = register_method(Method(
    name="deisenroth-peters",
    predict=unfiltered,
    controller=FILTERED,
    summary="Deisenroth & Peters 2012: unfiltered prediction, filtered execution",
))
