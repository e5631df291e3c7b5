"""``filtered-pilco`` (McAllister & Rasmussen 2017): belief-space prediction and execution.

Prediction: a distribution over the filter's future beliefs (paper eqs. 5-10,
``docs/belief-prediction.md``), so the optimiser sees the filter the controller will run.
Execution: the Bayes filter, the policy on ``m_{t|t}``.
"""

from algorithms.controllers import FILTERED
from algorithms.methods import Method, register_method
from algorithms.methods.predictions import filtered

METHOD = register_method(Method(
    name="filtered-pilco",
    predict=filtered,
    controller=FILTERED,
    summary="Filtered PILCO: belief-space prediction, filtered execution",
))
