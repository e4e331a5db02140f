"""Who commands what: each device's command channel has at most one owning controller.

Ownership is per device, with the channel recorded: a CiA 402 drive follows one command
mode at a time, so a second controller writing torque to a drive whose velocity another
controller writes would fight it just as much as a second velocity writer. A claim that
collides is refused with an error naming the owner; the only way to take a channel from its
owner is `transfer` (what `ControlLoop.switch` uses for a bumpless hand-over).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

from handbus.controllers.runtime.errors import OwnershipError


@dataclass(frozen=True)
class Claim:
    device: str
    channel: str
    owner: str


class CommandOwnership:
    def __init__(self) -> None:
        self._claims: dict[str, Claim] = {}

    def owner_of(self, device: str) -> Claim | None:
        return self._claims.get(device)

    def owned_by(self, owner: str) -> list[Claim]:
        return [c for c in self._claims.values() if c.owner == owner]

    def conflicts(self, owner: str, writes: Mapping[str, str], *, except_from: str | None = None) -> list[str]:
        """Why `owner` cannot take `writes` (one line per collision); `except_from`'s own
        claims do not count (they are being handed over)."""
        problems = []
        for device, channel in writes.items():
            claim = self._claims.get(device)
            if claim is None or claim.owner in (owner, except_from):
                continue
            if claim.channel == channel:
                problems.append(f"{device}.{channel} is owned by controller '{claim.owner}'")
            else:
                problems.append(f"{device} is commanded ({claim.channel}) by controller "
                                f"'{claim.owner}'; a device takes one command channel at a time")
        return problems

    def claim(self, owner: str, writes: Mapping[str, str]) -> None:
        problems = self.conflicts(owner, writes)
        if problems:
            owners = sorted({self._claims[d].owner for d in writes if d in self._claims} - {owner})
            raise OwnershipError(
                f"controller '{owner}' cannot command {', '.join(f'{d}.{c}' for d, c in writes.items())}: "
                + "; ".join(problems) + ". Deactivate "
                + " and ".join(f"'{o}'" for o in owners)
                + f" first, or hand over with switch({owners[0]!r}, <new controller>)")
        for device, channel in writes.items():
            self._claims[device] = Claim(device, channel, owner)

    def release(self, owner: str) -> list[Claim]:
        released = self.owned_by(owner)
        for claim in released:
            del self._claims[claim.device]
        return released

    def transfer(self, old: str, new: str, writes: Mapping[str, str]) -> list[Claim]:
        """Give `new` the channels in `writes`, taking them from `old` where it holds them;
        returns `old`'s claims that `new` did not take (now free). Nothing changes if
        `new` collides with a third controller."""
        problems = self.conflicts(new, writes, except_from=old)
        if problems:
            raise OwnershipError(f"controller '{new}' cannot take over from '{old}': "
                                 + "; ".join(problems))
        dropped = [c for c in self.release(old) if c.device not in writes]
        for device, channel in writes.items():
            self._claims[device] = Claim(device, channel, new)
        return dropped
