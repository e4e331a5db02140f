"""Device roles: what a node is to the controllers, so a catalog controller names the role it
reads or commands ("the fingertip F/T boards") and the rig says which nodes play it.

A rig file gives each node its role (``role = "finger_ft"`` in ``[[nodes]]``, handbus.rig_file);
a rig file without any role gets them from the node kinds when that is unambiguous (one
servo amp: the gripper; its F/T boards and tactile arrays: the fingertips').

The two-finger gripper (the first, second, fourth and fifth papers' controllers, and the
tactile contender) is `TwoFingerGripper`: the gripper motor and the fingertip boards, in
the rig file's order (left first on the reference rig).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

#: The roles and the node kind that can play each.
GRIPPER = "gripper"                  # servo_amp: the motor that closes both fingers (velocity)
FINGER_FT = "finger_ft"              # ft_board at a fingertip (its z axis: the grasp normal)
FINGER_TACTILE = "finger_tactile"    # tactile_array on a fingertip pad
OBJECT_TABLE = "object_table"        # ball_screw_table under the object (the experiments' load)
FINGER_JOINT = "finger_joint"        # servo_amp of one joint of a multi-joint finger (torque)
WRIST_FT = "wrist_ft"                # ft_board at the wrist

ROLE_KINDS = {GRIPPER: "servo_amp", FINGER_FT: "ft_board", FINGER_TACTILE: "tactile_array",
              OBJECT_TABLE: "ball_screw_table", FINGER_JOINT: "servo_amp", WRIST_FT: "ft_board"}


class RoleError(ValueError):
    """A rig that does not give a controller the devices it needs (names the role)."""


@dataclass(frozen=True)
class DeviceRoles:
    """role -> the names of the nodes that play it, in the rig file's order."""

    devices: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    rig: str = "?"
    #: Properties of the devices that the controllers need and the device layer knows (the
    #: tactile arrays' taxel layout: "taxel_layout"), given by whoever binds the rig.
    properties: Mapping[str, Any] = field(default_factory=dict)

    @classmethod
    def from_rig(cls, spec: Any, properties: Mapping[str, Any] | None = None) -> "DeviceRoles":
        """From a handbus.rig_file.RigSpec (any object with ``name`` and ``nodes`` whose items
        have ``name``, ``kind`` and ``role``)."""
        nodes = list(spec.nodes)
        given = {n.name: n.role for n in nodes if getattr(n, "role", None)}
        for node in nodes:
            role = given.get(node.name)
            if role is not None and role in ROLE_KINDS and ROLE_KINDS[role] != node.kind:
                raise RoleError(f"rig '{spec.name}': node '{node.name}' is a {node.kind} and cannot play role "
                                f"'{role}' (that takes a {ROLE_KINDS[role]})")
        if not given:
            given = _by_kind(nodes)
        devices: dict[str, list[str]] = {}
        for node in nodes:
            if node.name in given:
                devices.setdefault(given[node.name], []).append(node.name)
        return cls({r: tuple(names) for r, names in devices.items()}, rig=str(spec.name),
                   properties=dict(properties or {}))

    def of(self, role: str) -> tuple[str, ...]:
        return tuple(self.devices.get(role, ()))

    def missing(self, role: str, count: int) -> str | None:
        """Why this rig cannot give ``count`` devices of ``role`` (count 0: at least one), or None."""
        have = self.of(role)
        if (count and len(have) == count) or (not count and have):
            return None
        wanted = f"exactly {count}" if count else "at least one"
        return (f"role '{role}' ({ROLE_KINDS.get(role, 'device')}): {wanted} needed, rig '{self.rig}' has "
                f"{len(have)}{' (' + ', '.join(have) + ')' if have else ''}")

    def describe(self) -> dict[str, list[str]]:
        return {r: list(n) for r, n in self.devices.items()}


def _by_kind(nodes: Iterable[Any]) -> dict[str, str]:
    nodes = list(nodes)
    servos = [n for n in nodes if n.kind == "servo_amp"]
    out: dict[str, str] = {}
    if len(servos) == 1:          # one motor: a gripper; more are joints of a hand, named in the file
        out[servos[0].name] = GRIPPER
        out.update({n.name: FINGER_FT for n in nodes if n.kind == "ft_board"})
        out.update({n.name: FINGER_TACTILE for n in nodes if n.kind == "tactile_array"})
    out.update({n.name: OBJECT_TABLE for n in nodes if n.kind == "ball_screw_table"})
    return out


@dataclass(frozen=True)
class TwoFingerGripper:
    """The devices of a parallel two-finger gripper: one motor closing both fingers
    (velocity mode) and an F/T board (and optionally a tactile array) at each fingertip."""

    gripper: str
    ft: tuple[str, str]
    tactile: tuple[str, ...] = ()

    @classmethod
    def of(cls, roles: DeviceRoles, *, tactile: bool = False) -> "TwoFingerGripper":
        problems = [p for p in (roles.missing(GRIPPER, 1), roles.missing(FINGER_FT, 2),
                                roles.missing(FINGER_TACTILE, 2) if tactile else None) if p]
        if problems:
            raise RoleError("; ".join(problems))
        return cls(roles.of(GRIPPER)[0], roles.of(FINGER_FT), roles.of(FINGER_TACTILE) if tactile else ())

    @classmethod
    def of_rig(cls, spec: Any, *, tactile: bool = False) -> "TwoFingerGripper":
        return cls.of(DeviceRoles.from_rig(spec), tactile=tactile)

    def per_finger(self, inputs) -> tuple[float, float]:
        """(f, F) per finger, as the first paper writes eq. 12 (its eq. 9: m g = f1 + f2,
        F1 = F2): the mean Fx (friction, the weight felt) and the mean Fz (squeeze) of the
        fingertip boards. Averaging also halves the sensor noise."""
        fx = fz = 0.0
        for name in self.ft:
            w = inputs[name]["wrench"]
            if w is None:
                raise ValueError(f"no valid F/T sample from {name} yet")
            fx += float(w[0])
            fz += float(w[2])
        return fx / len(self.ft), fz / len(self.ft)

    def ft_reads(self) -> dict[str, str]:
        return {name: "wrench" for name in self.ft}
