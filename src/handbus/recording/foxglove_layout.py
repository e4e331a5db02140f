"""A Foxglove layout for a rig's channels (recordings and the live view alike).

    python -m handbus.recording.foxglove_layout --rig reference --out docs/foxglove/reference.layout.json

Panels: per F/T board a plot of its force (Fx, Fy, Fz) and one plot of every board's
torques; the grasp force against its reference (/grasp); each tactile array's image; the
motors' position, velocity and current, and the raw /<drive>/motor messages. Built with
the foxglove-sdk's layout classes (foxglove.layouts), so it is the format the app imports
(Layouts -> Import from file). docs/foxglove/reference.layout.json is this for the
packaged reference rig; a rig with other device names needs its own (the command above).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .mcap_schemas import GRASP_TOPIC

_AXES = (("x", "#4e79a7"), ("y", "#59a14f"), ("z", "#e15759"))


def build_layout(spec):
    import foxglove.layouts as fl

    def plot(title: str, series: list[tuple[str, str]], **series_kw):
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=value, label=label, enabled=True, **series_kw) for value, label in series],
            show_legend=True))

    def split(direction: str, panels: list):
        return fl.SplitContainer(direction=direction, items=[fl.SplitItem(content=p) for p in panels])

    boards = [n.name for n in spec.nodes if n.kind == "ft_board"]
    arrays = [n.name for n in spec.nodes if n.kind == "tactile_array"]
    drives = [n.name for n in spec.nodes if n.kind in ("servo_amp", "ball_screw_table")]

    wrench_row = [plot(f"{b} force (N)", [(f"/{b}/wrench.force.{a}", f"F{a}") for a, _ in _AXES]) for b in boards]
    if boards:
        wrench_row.append(plot("torques (N m)", [(f"/{b}/wrench.torque.{a}", f"{b} M{a}")
                                                 for b in boards for a, _ in _AXES]))
    grasp = fl.PlotPanel(title="grasp force vs reference (N per finger)", config=fl.PlotConfig(paths=[
        fl.PlotSeries(value=f"{GRASP_TOPIC}.force", label="F measured", enabled=True),
        fl.PlotSeries(value=f"{GRASP_TOPIC}.reference", label="F_r reference", enabled=True, line_style="dashed"),
    ], show_legend=True))
    images = [fl.ImagePanel(title=f"{a} pressure (codes)", config=fl.ImageConfig(
        image_mode=fl.ImageModeConfig(image_topic=f"/{a}/image"))) for a in arrays]
    contact = plot("tactile total force (N)", [(f"/{a}/tactile.total_force", a) for a in arrays])
    motors = [plot(f"{d} position / velocity / current",
                   [(f"/{d}/motor.position", "position"), (f"/{d}/motor.velocity", "velocity"),
                    (f"/{d}/motor.current", "current (A)")]) for d in drives]
    raw = [fl.RawMessagesPanel(title=f"{d} state", config=fl.RawMessagesConfig(topic_path=f"/{d}/motor"))
           for d in drives[:1]]
    rows = [split("row", [*wrench_row, grasp]), split("row", [*images, contact]), split("row", [*motors, *raw])]
    return fl.Layout(content=split("column", rows))


def layout_json(spec) -> str:
    import json
    return json.dumps(json.loads(build_layout(spec).to_json()), indent=1) + "\n"   # reviewable diffs


def main(argv: list[str] | None = None) -> int:
    from handbus.rig_catalog import DEFAULT_RIG
    from handbus.rig_file import load_rig

    p = argparse.ArgumentParser(prog="python -m handbus.recording.foxglove_layout", description=__doc__.split("\n\n")[0])
    p.add_argument("--rig", default=DEFAULT_RIG, help="a packaged rig's name or a rig TOML file (default: reference)")
    p.add_argument("--out", type=Path, help="where to write the layout (default: stdout)")
    args = p.parse_args(argv)
    from handbus.rig_catalog import looks_like_name, packaged_rig
    spec = load_rig(packaged_rig(args.rig) if looks_like_name(args.rig) else args.rig)
    text = layout_json(spec)
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text)
        print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
