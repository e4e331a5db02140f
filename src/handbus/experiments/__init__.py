"""The experiments `handctl run NAME` knows: name -> Experiment (see base.py).

Each experiment lives in a module of this package that defines ``EXPERIMENT``. A module that
is not there (yet) is skipped, so experiments can be added one at a time; one that is there
but fails to import is an error, not a silently missing experiment.
"""

from __future__ import annotations

import importlib

from handbus.experiments.base import Experiment

#: The modules that may define an experiment, in the order `handctl run --list` shows them.
_MODULES = ("grasp_under_slip", "handover", "wall_push", "tactile_adaptive_grasp", "force_step", "fuzzy_slip")


def _load() -> dict[str, Experiment]:
    found: dict[str, Experiment] = {}
    for module_name in _MODULES:
        qualified = f"{__name__}.{module_name}"
        try:
            module = importlib.import_module(qualified)
        except ModuleNotFoundError as exc:
            if exc.name != qualified:     # the module is there; something it imports is not
                raise
            continue
        experiment = module.EXPERIMENT
        if experiment.name in found:
            raise RuntimeError(f"two experiments named '{experiment.name}' ({qualified} and another module)")
        found[experiment.name] = experiment
    return found


EXPERIMENTS: dict[str, Experiment] = _load()


def get_experiment(name: str) -> Experiment:
    """The experiment called ``name``; ValueError listing the known ones otherwise."""
    try:
        return EXPERIMENTS[name]
    except KeyError:
        raise ValueError(f"unknown experiment '{name}'; known: {', '.join(sorted(EXPERIMENTS)) or 'none'} "
                         f"(handctl run --list describes them)") from None


__all__ = ["EXPERIMENTS", "Experiment", "get_experiment"]
