"""``pilco`` (Deisenroth & Rasmussen 2011): unfiltered prediction, the policy on raw observations.

Prediction: the latent state ``X_t ~ N(mu_t, Sigma_t)``; the policy sees ``Z_t = X_t + eps_t``
(input covariance ``Sigma_t + Sigma_eps``), so the optimiser accounts for the noise the
controller will see. Execution: ``u_t = pi(z_t)``.
"""

from algorithms.controllers import OBSERVATION_FEEDBACK
from algorithms.methods import Method, register_method
from algorithms.methods.predictions import unfiltered

METHOD = register_method(Method(
    name="pilco",
    predict=unfiltered,
    controller=OBSERVATION_FEEDBACK,
    summary="PILCO: unfiltered prediction, policy on the raw observation",
))
