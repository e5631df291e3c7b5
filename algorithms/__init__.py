"""The learning methods of fpilco and the JAX GP/belief core they are built on.

* ``algorithms.core``: the mathematics (GPs, moment matching, policies, filters, the belief
  prediction, the Direct method), pure JAX in float64. Importing it switches JAX to float64
  and changes nothing else in the process.
* ``algorithms.methods``: the four methods (``pilco``, ``dallaire``, ``deisenroth-peters``,
  ``filtered-pilco``) and the registry a fifth one joins.
* ``algorithms.runtime.configure()``: the explicit process set-up (one core, one BLAS thread,
  compilation cache) that the ``fpilco`` command line calls.

The methods know no simulator: ``algorithms`` never imports ``harness``.
"""

__all__ = ["Method", "get_method", "load_controller", "method_names", "register_method"]

_LAZY = {
    "Method": "algorithms.methods",
    "get_method": "algorithms.methods",
    "method_names": "algorithms.methods",
    "register_method": "algorithms.methods",
    "load_controller": "algorithms.checkpoint",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'algorithms' has no attribute {name!r}")
