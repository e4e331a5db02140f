"""The rigs that ship with handbus, found by name: ``--rig reference`` means the packaged
``handbus/rigs/reference.toml``; anything with a path separator or a ``.toml`` suffix is a file.

A packaged rig is package data (it works from an installed wheel, outside any checkout). Its
relative paths (the MuJoCo model, the calibration directory) resolve against the file, as
every rig file's do, so a copy made with :func:`copy_rig` keeps working when the calibration
directory is copied beside it (the models are found in the package by name).
"""

from __future__ import annotations

import shutil
from importlib import resources
from pathlib import Path

from handbus.errors import ConfigError

#: The rig the tools use when none is given (the first paper's two-finger gripper).
DEFAULT_RIG = "reference"


def rigs_dir() -> Path:
    return Path(str(resources.files("handbus").joinpath("rigs")))


def packaged_rigs() -> dict[str, Path]:
    """Name -> path of every packaged rig file."""
    return {p.stem: p for p in sorted(rigs_dir().glob("*.toml"))}


def packaged_rig(name: str) -> Path:
    rigs = packaged_rigs()
    if name not in rigs:
        raise ConfigError(f"no packaged rig {name!r}; packaged rigs: {', '.join(rigs)} "
                          f"(or give a rig file's path)")
    return rigs[name]


def looks_like_name(arg: str | Path) -> bool:
    s = str(arg)
    return "/" not in s and "\\" not in s and not s.endswith(".toml") and s not in ("", ".", "..")


def resolve_rig(arg: str | Path | None) -> Path:
    """``None`` -> the default packaged rig; a name -> that packaged rig; else the file path
    (an existing file wins over a packaged name, so a local ``reference`` file is not shadowed)."""
    if arg is None:
        return packaged_rig(DEFAULT_RIG)
    path = Path(arg)
    if path.is_file() or not looks_like_name(arg):
        return path
    return packaged_rig(str(arg))


def copy_rig(name: str, dest: Path) -> Path:
    """Copy packaged rig ``name`` (and its calibration directory) to ``dest`` (a directory, or
    a ``.toml`` file name). Returns the new rig file. Refuses to overwrite."""
    src = packaged_rig(name)
    dest = Path(dest)
    target = dest if dest.suffix == ".toml" else dest / src.name
    if target.exists():
        raise ConfigError(f"{target} exists: not overwritten (choose another destination)")
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, target)
    calibration = src.parent / "calibration"
    dest_cal = target.parent / "calibration"
    if calibration.is_dir():
        dest_cal.mkdir(exist_ok=True)
        for f in sorted(calibration.glob("*.toml")):
            if not (dest_cal / f.name).exists():
                shutil.copyfile(f, dest_cal / f.name)
    return target
