"""manifest.json of a recording: what is in the directory and how complete it is.

Written when the recording starts (``complete: false``) and again when it stops cleanly
(``complete: true`` with the counts), so a directory whose manifest still says
``complete: false`` came from a recorder that was killed: its files hold what was written
up to then (see raw_log and telemetry_table for how much a kill can lose).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

MANIFEST = "manifest.json"
FORMAT_VERSION = 1


def write_manifest(directory: Path, document: dict) -> Path:
    path = directory / MANIFEST
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"recording_format": FORMAT_VERSION, **document}, indent=1) + "\n")
    os.replace(tmp, path)
    return path


def read_manifest(directory: Path) -> dict:
    path = directory / MANIFEST
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{directory} is not a recording: it has no {MANIFEST}") from None
    except ValueError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
