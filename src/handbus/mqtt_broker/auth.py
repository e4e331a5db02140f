"""User names and passwords from a Mosquitto password file (as ``mosquitto_passwd`` writes it).

One ``user:hash`` per line. The two hashes Mosquitto 2 writes are understood:

- ``$7$<iterations>$<salt b64>$<hash b64>``: PBKDF2-HMAC-SHA512, 64-byte key (the default
  of ``mosquitto_passwd`` since 2.0);
- ``$6$<salt b64>$<hash b64>``: SHA-512 over the password followed by the salt
  (``mosquitto_passwd -H sha512``, the default of Mosquitto 1.6 and earlier).

Plain-text passwords are refused when the file is loaded, with the command that hashes
them, so a broker never quietly runs with a file Mosquitto itself would not accept.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
from dataclasses import dataclass
from pathlib import Path


class PasswordFileError(ValueError):
    """The password file cannot be used; the message names the line and the fix."""


@dataclass(frozen=True)
class _Hash:
    algorithm: str          # "pbkdf2-sha512" or "sha512"
    iterations: int
    salt: bytes
    digest: bytes

    def matches(self, password: bytes) -> bool:
        if self.algorithm == "pbkdf2-sha512":
            candidate = hashlib.pbkdf2_hmac("sha512", password, self.salt, self.iterations,
                                            len(self.digest))
        else:
            candidate = hashlib.sha512(password + self.salt).digest()
        return hmac.compare_digest(candidate, self.digest)


def _b64(text: str, where: str) -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise PasswordFileError(f"{where}: '{text}' is not base64; recreate the entry with "
                                f"mosquitto_passwd") from None


def _parse_hash(text: str, where: str) -> _Hash:
    parts = text.split("$")
    if len(parts) == 5 and parts[1] == "7":
        try:
            iterations = int(parts[2])
        except ValueError:
            raise PasswordFileError(f"{where}: iteration count '{parts[2]}' is not a number") from None
        if iterations < 1:
            raise PasswordFileError(f"{where}: iteration count {iterations} must be at least 1")
        return _Hash("pbkdf2-sha512", iterations, _b64(parts[3], where), _b64(parts[4], where))
    if len(parts) == 4 and parts[1] == "6":
        return _Hash("sha512", 0, _b64(parts[2], where), _b64(parts[3], where))
    raise PasswordFileError(f"{where}: the password is not a $6$ or $7$ hash (plain text?); "
                            f"hash the file with: mosquitto_passwd -U FILE")


class PasswordFile:
    """The accounts of one password file; ``check(user, password)`` is all the broker asks."""

    def __init__(self, hashes: dict[str, _Hash], source: str = "<memory>"):
        self._hashes = hashes
        self.source = source

    @classmethod
    def load(cls, path: Path) -> "PasswordFile":
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise PasswordFileError(f"cannot read password file {path}: {exc.strerror}; create "
                                    f"it with: mosquitto_passwd -c {path} USER") from None
        return cls.parse(text, str(path))

    @classmethod
    def parse(cls, text: str, source: str = "<memory>") -> "PasswordFile":
        hashes: dict[str, _Hash] = {}
        for number, raw in enumerate(text.splitlines(), start=1):
            line = raw.strip()
            if not line or line.startswith("#"):
                continue
            where = f"{source} line {number}"
            user, sep, hashed = line.partition(":")
            if not sep or not user:
                raise PasswordFileError(f"{where}: expected 'user:hash', got {line!r}")
            hashes[user] = _parse_hash(hashed, where)
        return cls(hashes, source)

    @property
    def users(self) -> list[str]:
        return sorted(self._hashes)

    def check(self, username: str, password: bytes | None) -> bool:
        """True only for a known user with the right password."""
        entry = self._hashes.get(username)
        if entry is None or password is None:
            return False
        return entry.matches(password)
