"""Wire protocol of the hand bus: identifiers, definitions (DBC/EDS) and codecs.

See docs/protocol.md for the human-readable contract. Shared by the host drivers and the
emulated firmware (both sides of the wire), so it holds no behaviour, only layouts.
"""

from importlib import resources


def definition_path(name: str):
    """Path of a shipped protocol definition file (``hand.dbc``, ``servo_amp.eds``...)."""
    return resources.files(__package__).joinpath(name)
