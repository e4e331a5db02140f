"""An F/T calibration as TOML text, the form it crosses MQTT in (ft_info, ft_calibration).

The daemon and `handctl calibrate ft` exchange the calibration file's own text
(docs/calibration.md), so the one loader that checks files, handbus.ft_calibration's,
checks what arrives too: the text goes through a private temporary file into
``load_calibration``, and every rule of the format (keys, shapes, finite numbers, a matrix
that is not singular) holds for it exactly as for a file on disk.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from handbus.errors import ConfigError
from handbus.ft_calibration import Calibration, dump_calibration, load_calibration


def calibration_to_toml(cal: Calibration) -> str:
    return dump_calibration(cal)


def calibration_from_toml(text: str, *, source: str = "<text>") -> Calibration:
    """The calibration in ``text`` (ConfigError naming ``source`` if it is not a valid one)."""
    with tempfile.TemporaryDirectory(prefix="ft-calibration-") as directory:
        path = Path(directory) / "calibration.toml"
        path.write_text(text, encoding="utf-8")
        try:
            cal = load_calibration(path)
        except ConfigError as exc:
            # the loader names the temporary file; name what the text came from instead
            raise ConfigError(str(exc).replace(str(path), source)) from None
    return dataclasses.replace(cal, source=source)
