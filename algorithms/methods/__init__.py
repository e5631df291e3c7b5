"""The learning methods, registered by name: each is a prediction and a controller.

A :class:`Method` says how the policy optimiser predicts the expected total cost (its
``predict``) and what runs during execution (its ``controller``). The paper's four:

======================  =============================================  =====================
name                    prediction                                     execution
======================  =============================================  =====================
``pilco``               unfiltered: states, policy on ``Z = X + eps``  policy on raw ``z_t``
``dallaire``            MAP: the GP mean's point trajectory            filter, ``m_{t|t}``
``deisenroth-peters``   unfiltered (as ``pilco``)                      filter, ``m_{t|t}``
``filtered-pilco``      a distribution over beliefs (eqs. 5-10)        filter, ``m_{t|t}``
======================  =============================================  =====================

Beyond the paper, ``filtered-pilco-belief``: Filtered PILCO whose policy sees the whole
belief, its mean and log standard deviations (``policy_input="belief"``).

A fifth method is one module that builds a :class:`Method` and calls :func:`register_method`;
``fpilco run --plugin my_module --algorithm my-method`` imports it (as do installed packages
that declare an ``fpilco.methods`` entry point). See the README for an example.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path

from algorithms.controllers import ControllerKind
from algorithms.methods.predictions import Prediction

ENTRY_POINT_GROUP = "fpilco.methods"


@dataclass(frozen=True)
class Method:
    """A learning method.

    Attributes:
        name: the registered name (``fpilco run --algorithm NAME``).
        predict: ``(policy, dynamics, problem) -> Prediction``, pure JAX and differentiable in
            the policy; the optimiser minimises ``prediction.cost_mean.sum()``.
        controller: the :class:`~algorithms.controllers.ControllerKind` run during execution.
        summary: one line for listings and reports.
        policy_input: what the policy sees, ``"state"`` (a state estimate: the observation or
            the belief mean, as the controller feeds it) or ``"belief"`` (the belief's mean
            and log standard deviations; its ``predict`` then wraps the policy in a
            :class:`~algorithms.core.BeliefPolicy`). It sets the policy's size
            (:func:`~algorithms.policy.initial_policy_params`).
    """

    name: str
    predict: Callable
    controller: ControllerKind
    summary: str = ""
    policy_input: str = "state"

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"a method needs a non-empty name, got {self.name!r}")
        if not callable(self.predict):
            raise ValueError(f"method {self.name!r}: predict must be callable")
        if not isinstance(self.controller, ControllerKind):
            raise ValueError(f"method {self.name!r}: controller must be a ControllerKind")
        if self.policy_input not in ("state", "belief"):
            raise ValueError(f"method {self.name!r}: policy_input must be 'state' or 'belief', "
                             f"got {self.policy_input!r}")


_REGISTRY: dict[str, Method] = {}
_BUILTIN_MODULES = ("pilco", "dallaire", "deisenroth_peters", "filtered_pilco",
                    "filtered_pilco_belief")
_loaded = {"builtins": False, "entry_points": False}


def register_method(method: Method, *, replace: bool = False) -> Method:
    """Add ``method`` to the registry (``replace=True`` to overwrite a name); returns it."""
    if not isinstance(method, Method):
        raise ValueError(f"register_method takes a Method, got {type(method).__name__}")
    existing = _REGISTRY.get(method.name)
    if existing is not None and existing is not method and not replace:
        raise ValueError(f"a method named {method.name!r} is already registered")
    _REGISTRY[method.name] = method
    return method


def _load_builtins() -> None:
    if not _loaded["builtins"]:
        _loaded["builtins"] = True
        for module in _BUILTIN_MODULES:
            importlib.import_module(f"algorithms.methods.{module}")


def _load_entry_points() -> None:
    if not _loaded["entry_points"]:
        _loaded["entry_points"] = True
        for entry in entry_points(group=ENTRY_POINT_GROUP):
            entry.load()


def method_names() -> list[str]:
    """The registered names, sorted."""
    _load_builtins()
    _load_entry_points()
    return sorted(_REGISTRY)


def get_method(name: str) -> Method:
    """The method registered as ``name``; a ``ValueError`` listing the known ones otherwise."""
    _load_builtins()
    if name not in _REGISTRY:
        _load_entry_points()
    if name not in _REGISTRY:
        raise ValueError(f"unknown algorithm {name!r}; known algorithms: "
                         f"{', '.join(method_names())}")
    return _REGISTRY[name]


def load_plugin(spec: str) -> None:
    """Import a plugin that registers methods: a module name or a path to a ``.py`` file."""
    path = Path(spec)
    if spec.endswith(".py"):
        if not path.is_file():
            raise ValueError(f"plugin file {spec} does not exist")
        name = f"fpilco_plugin_{path.stem}"
        if name in sys.modules:
            return
        module_spec = importlib.util.spec_from_file_location(name, path)
        if module_spec is None or module_spec.loader is None:
            raise ValueError(f"cannot import plugin file {spec}")
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[name] = module
        try:
            module_spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]
            raise
        return
    try:
        importlib.import_module(spec)
    except ImportError as error:
        raise ValueError(f"cannot import plugin module {spec!r}: {error}") from error


__all__ = ["Method", "Prediction", "get_method", "load_plugin", "method_names",
           "register_method"]
