"""The shape of every command's reply (commands.py, docs/mqtt_api.md): ``ok``/``error``
replies (messages cut at MAX_MESSAGE), CommandError (a refusal with its code), the payload
decode and how a command name from the topic is quoted.
"""

from __future__ import annotations

from handbus.daemon.api.payload import decode_params


class CommandError(Exception):
    def __init__(self, code: str, message: str):
        super().__init__(message)
        self.code = code
        self.message = message


#: Longest error message in a reply: it quotes at most a few values, never a payload.
MAX_MESSAGE = 1000


def ok(result: dict | None = None) -> dict:
    return {"ok": True, "result": result or {}}


def error(code: str, message: str) -> dict:
    if len(message) > MAX_MESSAGE:
        message = message[:MAX_MESSAGE - 3] + "..."
    return {"ok": False, "error": {"code": code, "message": message}}


def parse_payload(payload: bytes) -> dict:
    """The parameters of a request (``PayloadError``: the reply is ``bad_json``)."""
    return decode_params(payload)


def _shown(name: str) -> str:
    """A command name from the topic, quoted in a message: cut short, as a client sent it."""
    return name if len(name) <= 64 else name[:64] + "..."
