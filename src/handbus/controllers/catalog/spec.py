"""What a catalog entry is: a named, composed controller with its parameter specs, the device
roles it reads and commands, and a builder that binds it to a rig and checks its stability
at the loop period before anything runs."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping

from handbus.controllers.catalog.roles import ROLE_KINDS, DeviceRoles, RoleError
from handbus.controllers.runtime import Controller


@dataclass(frozen=True)
class ParamSpec:
    """One settable number: its unit, default (None: derived, e.g. critically damped gains),
    the range it is checked against, and what it does."""

    name: str
    default: float | None
    unit: str
    help: str
    minimum: float
    maximum: float

    def check(self, value) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{self.name} must be a number ({self.unit or 'no unit'}), got {value!r}")
        value = float(value)
        if not math.isfinite(value) or not self.minimum <= value <= self.maximum:
            raise ValueError(f"{self.name} = {value:g} {self.unit} is outside "
                             f"[{self.minimum:g}, {self.maximum:g}] {self.unit}".rstrip())
        return value

    def describe(self) -> dict:
        return {"name": self.name, "default": self.default, "unit": self.unit, "help": self.help,
                "minimum": self.minimum, "maximum": self.maximum}


@dataclass(frozen=True)
class RoleUse:
    """``count`` devices of ``role`` (0: one or more), the signals read from each and the
    command channel written to each (None: read only)."""

    role: str
    count: int
    reads: tuple[str, ...] = ()
    writes: str | None = None

    def describe(self) -> dict:
        return {"role": self.role, "kind": ROLE_KINDS.get(self.role), "count": self.count or "1+",
                "reads": list(self.reads), "writes": self.writes}


class MissingRoleError(RoleError):
    """The rig has no (or not enough) devices for a role the controller needs."""


class UnstableError(ValueError):
    """The controller's own stability check refuses these parameters at this loop period
    (a ValueError: a bad parameter, refused before anything moves)."""


@dataclass(frozen=True)
class Entry:
    """A catalog controller. ``factory(roles, params, period_s)`` builds it bound to a rig's
    devices; `build` checks roles and parameters first and its stability after."""

    name: str
    paper: str                   # which paper and which equations
    summary: str
    params: tuple[ParamSpec, ...]
    roles: tuple[RoleUse, ...]
    factory: Callable[[DeviceRoles, dict, float], Controller]
    kind: str = "grasp"          # grasp (holds an object once closed), closing, jog
    #: Properties of the rig the binder must give (DeviceRoles.properties): what neither the
    #: roles nor the parameters say, e.g. a hand's kinematics.
    needs: tuple[str, ...] = ()

    def param(self, name: str) -> ParamSpec:
        for p in self.params:
            if p.name == name:
                return p
        raise ValueError(f"{self.name}: no parameter '{name}' (parameters: "
                         f"{', '.join(p.name for p in self.params) or 'none'})")

    def resolve(self, overrides: Mapping[str, Any] | None = None, *, ignore_unknown: bool = False) -> dict:
        """The defaults, with ``overrides`` checked against their specs (unknown names refused
        unless ``ignore_unknown``: a caller passing one set of parameters to several entries)."""
        params = {p.name: p.default for p in self.params}
        for key, value in (overrides or {}).items():
            if key not in params:
                if ignore_unknown:
                    continue
                self.param(key)         # raises, listing the parameters
            params[key] = None if value is None and params[key] is None else self.param(key).check(value)
        return params

    def missing(self, roles: DeviceRoles) -> list[str]:
        """Why ``roles``' rig cannot run this controller (empty: it can)."""
        problems = [p for p in (roles.missing(u.role, u.count) for u in self.roles) if p]
        problems += [f"rig property '{n}' not given for rig '{roles.rig}' (DeviceRoles.properties, bound by "
                     f"handbus.rig_binding: a hand's from its rig file's [hand] and its drives once they are up)"
                     for n in self.needs if n not in roles.properties]
        return problems

    def build(self, roles: DeviceRoles, params: Mapping[str, Any] | None = None, period_s: float = 0.002,
              *, ignore_unknown: bool = False) -> Controller:
        problems = self.missing(roles)
        if problems:
            raise MissingRoleError(f"controller '{self.name}' cannot run on rig '{roles.rig}': " + "; ".join(problems))
        controller = self.factory(roles, self.resolve(params, ignore_unknown=ignore_unknown), period_s)
        try:
            reason = controller.check_stability(period_s)
        except ValueError as exc:
            reason = str(exc)
        if reason:
            raise UnstableError(f"controller '{self.name}' is not stable at {period_s * 1e3:g} ms: {reason}")
        return controller

    def describe(self, roles: DeviceRoles | None = None) -> dict:
        out = {"name": self.name, "kind": self.kind, "paper": self.paper, "summary": self.summary,
               "params": [p.describe() for p in self.params], "roles": [u.describe() for u in self.roles]}
        if roles is not None:
            missing = self.missing(roles)
            out["servable"] = not missing
            out["missing"] = missing
        return out
