"""handctl plot: a figure (PNG) of a recording's telemetry or of a raw CAN log.

    handctl plot rec/run1                                   # one panel per quantity, SI units, state bands
    handctl plot rec/run1 --signals ft_left.gauge0 gripper.velocity_inc_s --out grip.png
    handctl plot trace.blf --signals FT_SAMPLE_A.Gauge0 "TPDO1@gripper.Velocity actual value"

FILE_OR_DIR: a recording directory (its Parquet telemetry; its raw log when it has no
telemetry), one device's telemetry directory or .parquet file, or a raw log (.blf, .asc, ...)
decoded with hand.dbc and the drives' EDS (signal names: handbus/handctl/tools/plot_data.py).
The figure goes to --out (default: plot.png in the recording, or the log's name with .png).
An unknown signal is refused with the list of the ones there are.

A recording's telemetry without --signals is drawn for a person to read at a glance
(handbus/handctl/tools/plot_figure.py): one panel per physical quantity in SI (a --direct
recording's wire units converted with the rig file: --rig, else the packaged rig of the
recording's name), lines named by device, statuswords and modes as state bands, the whole
recording on the time axis.
"""

from __future__ import annotations

from pathlib import Path

from handbus.cli_common import EXIT_FAILED, EXIT_PASSED, BadInput

NAME = "plot"
HELP = "plot a recording (telemetry) or a raw CAN log to a PNG"
ORDER = 34

_MAX_PANELS = 12


def add_arguments(parser) -> None:
    parser.add_argument("source", type=Path, metavar="FILE_OR_DIR", help="recording directory, .parquet or raw log")
    parser.add_argument("--signals", nargs="+", metavar="SIGNAL", help="what to plot (default: see above)")
    parser.add_argument("--rig", type=Path, metavar="RIG.toml", help="raw logs: node names from this rig file")
    parser.add_argument("--out", type=Path, metavar="PNG", help="where to write the figure")
    parser.add_argument("--title", help="figure title (default: the source's name)")


def _series(args):
    from handbus.handctl.tools.direct_bus import load_rig_file
    from handbus.handctl.tools.plot_data import raw_log_series, telemetry_series

    src: Path = args.source
    if not src.exists():
        raise BadInput(f"{src}: no such file or directory")
    if src.is_dir() and (src / "manifest.json").is_file():
        from handbus.recording import read_recording
        try:
            rec = read_recording(src)
            tables = {d: rec.telemetry(d) for d in rec.devices}
        except (FileNotFoundError, ValueError, KeyError) as exc:
            raise BadInput(f"{src}: {exc}") from None
        if tables and not args.signals:
            return _Figure(tables, _rig_of(args, rec.manifest.get("rig"))), src / "plot.png"
        if tables:
            return telemetry_series(tables, args.signals), src / "plot.png"
        if rec.raw_path.is_file():
            return raw_log_series(rec.frames(), args.signals, load_rig_file(args.rig)), src / "plot.png"
        raise BadInput(f"{src}: the recording has neither telemetry nor a raw log")
    if src.is_dir() or src.suffix == ".parquet":
        from handbus.recording import read_telemetry_dir
        import pyarrow.parquet as pq
        try:
            table = read_telemetry_dir(src) if src.is_dir() else pq.read_table(src)
        except (FileNotFoundError, OSError, ValueError) as exc:
            raise BadInput(f"{src}: {exc}") from None
        device = (src if src.is_dir() else src.parent).name
        where = (src if src.is_dir() else src.parent) / "plot.png"
        if not args.signals:
            return _Figure({device: table}, _rig_of(args, None)), where
        return telemetry_series({device: table}, args.signals), where
    from handbus.handctl.commands.replay import checked_frames, read_log
    spec = load_rig_file(args.rig)
    return raw_log_series(checked_frames(read_log(src), src), args.signals, spec), src.with_suffix(".png")


class _Figure:
    """A recording's telemetry, for plot_figure (the default view)."""

    def __init__(self, tables: dict, spec):
        self.tables, self.spec = tables, spec

    def empty(self) -> bool:
        return all(t.num_rows == 0 for t in self.tables.values())


def _rig_of(args, rig_name: str | None):
    """The rig file that names the nodes and scales the wire units: --rig, else the packaged
    rig of the recording's name, else None (wire units stay, labelled)."""
    from handbus.handctl.tools.direct_bus import load_rig_file
    from handbus.rig_catalog import packaged_rigs

    if args.rig is not None:
        return load_rig_file(args.rig)
    path = packaged_rigs().get(rig_name or "")
    return load_rig_file(path) if path is not None else None


def plot_series(series, out: Path, title: str) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[str, list] = {}
    for s in series:
        groups.setdefault(s.group, []).append(s)
    names = list(groups)[:_MAX_PANELS]
    fig, axes = plt.subplots(len(names), 1, figsize=(10, 2.2 * len(names) + 0.8), sharex=True, squeeze=False)
    for ax, group in zip(axes[:, 0], names):
        for s in groups[group]:
            ax.plot(s.t, s.y, lw=0.9, label=s.name.split(".", 1)[-1] if s.name.startswith(group) else s.name)
        ax.set_ylabel(group, fontsize=8)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=min(3, len(groups[group])))
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(title + (f"  ({len(groups) - len(names)} more panels not shown)" if len(groups) > len(names) else ""))
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def run(args) -> int:
    from handbus.handctl.tools.plot_data import UnknownSignal

    try:
        series, default_out = _series(args)
    except UnknownSignal as exc:
        raise BadInput(str(exc)) from None
    out = args.out or default_out
    if not out.parent.is_dir():
        raise BadInput(f"--out {out}: the directory {out.parent} does not exist")
    if out.suffix.lower() != ".png":
        raise BadInput(f"--out {out}: the figure is a PNG; name it *.png")
    if isinstance(series, _Figure):
        from handbus.handctl.tools.plot_figure import telemetry_figure
        if series.empty():
            print(f"handctl plot: {args.source}: nothing to plot (the telemetry has no rows: was anything "
                  f"streaming? handctl record --direct --bring-up records a rig no host runs)")
            return EXIT_FAILED
        drawn = telemetry_figure(series.tables, series.spec, out, args.title or args.source.name)
        print(f"wrote {out} ({drawn['lines']} signals, {drawn['samples']} samples, {len(drawn['panels'])} panels)")
        return EXIT_PASSED
    if not series or all(len(s.t) == 0 for s in series):
        print(f"handctl plot: {args.source}: nothing to plot (no samples of the chosen signals)")
        return EXIT_FAILED
    plot_series(series, out, args.title or args.source.name)
    print(f"wrote {out} ({len(series)} signals, {sum(len(s.t) for s in series)} samples)")
    return EXIT_PASSED
