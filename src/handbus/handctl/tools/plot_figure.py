"""The figure of a recording's telemetry, for a person to read at a glance (`handctl plot`).

One panel per physical quantity in SI with the unit on the axis (plot_units: N, N m, rad,
rad/s, m, A, Pa), every line named by its device (the rig file's names, not node numbers);
statuswords, modes and states as coloured bands in a panel of their own, not as analog
traces; the time axis spans the whole recording (the earliest to the latest row of any
device); legends outside the panels, on the right, so they never cover data; the title in
its own space above the panels (constrained layout).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from handbus.handctl.tools.plot_units import DIAGNOSTIC_DEVICES, QUANTITIES, Converted, convert, state_names

MAX_PANELS = 12
_BAND_COLOURS = ["#4c72b0", "#dd8452", "#55a868", "#c44e52", "#8172b3", "#937860", "#da8bc3", "#8c8c8c",
                 "#ccb974", "#64b5cd"]


def device_columns(table) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(t, {field: values}) of a pyarrow table: numeric and boolean columns, and string state columns."""
    import pyarrow as pa

    t = np.asarray(table.column("t").to_numpy(zero_copy_only=False), dtype=float)
    columns = {}
    for name in table.column_names:
        typ = table.schema.field(name).type
        if name == "t":
            continue
        if pa.types.is_integer(typ) or pa.types.is_floating(typ) or pa.types.is_boolean(typ):
            columns[name] = np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=float)
        elif (pa.types.is_string(typ) or pa.types.is_large_string(typ)) and name == "state":
            columns[name] = np.asarray(table.column(name).to_pylist(), dtype=object)
    return t, columns


def _panels(lines: list[tuple[np.ndarray, Converted]]) -> list[tuple[str, str, list]]:
    order = {q: i for i, q in enumerate(QUANTITIES)}
    groups: dict[tuple[str, str], list] = {}
    for t, line in lines:
        groups.setdefault((line.quantity, line.unit), []).append((t, line))
    keys = sorted(groups, key=lambda k: (order.get(k, len(order)), k))
    return [(q, u, groups[(q, u)]) for q, u in keys]


def _runs(t: np.ndarray, names: list[str]) -> list[tuple[float, float, str]]:
    """(start, end, name) of each run of one state."""
    runs = []
    start = 0
    for i in range(1, len(names) + 1):
        if i == len(names) or names[i] != names[start]:
            end = t[i] if i < len(names) else t[-1]
            runs.append((float(t[start]), float(end), names[start]))
            start = i
    return runs


def telemetry_figure(tables: dict, spec, out: Path, title: str) -> dict:
    """Draw ``tables`` ({device: pyarrow.Table}) to ``out``; what was drawn: lines, samples,
    the panels' y labels and legend entries, the time span, and whether every legend lies
    outside its panel and the title above them (checked on the drawn figure)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines: list[tuple[np.ndarray, Converted]] = []
    bands: list[tuple[str, np.ndarray, list[str]]] = []
    t_min, t_max = np.inf, -np.inf
    for device in sorted(tables):
        if device in DIAGNOSTIC_DEVICES:
            continue
        t, columns = device_columns(tables[device])
        if t.size == 0:
            continue
        t_min, t_max = min(t_min, t.min()), max(t_max, t.max())
        converted, states = convert(device, columns, spec)
        lines += [(t, c) for c in converted]
        for field in states:
            bands.append((f"{device} {'mode' if field == 'mode' else 'state'}", t, state_names(field, columns[field])))
    panels = _panels(lines)
    shown = panels[:MAX_PANELS - (1 if bands else 0)]
    n_axes = len(shown) + (1 if bands else 0)
    if n_axes == 0:
        return {"lines": 0, "samples": 0, "panels": []}
    heights = [2.2] * len(shown) + ([0.45 * len(bands) + 0.6] if bands else [])
    fig, axes = plt.subplots(n_axes, 1, figsize=(12, sum(heights) + 1.2), sharex=True, squeeze=False,
                             gridspec_kw={"height_ratios": heights}, layout="constrained")
    axes = axes[:, 0]
    for ax, (quantity, unit, members) in zip(axes, shown):
        devices = {line.device for _, line in members}
        for t, line in members:
            label = line.device if len(devices) == len(members) else f"{line.device} {line.field}"
            ax.plot(t, line.y, lw=0.9, label=label)
        ax.set_ylabel(f"{quantity} [{unit}]" if unit else quantity, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0)
    if bands:
        ax = axes[-1]
        colours: dict[str, str] = {}
        for row, (label, t, names) in enumerate(bands):
            for start, end, name in _runs(t, names):
                colour = colours.setdefault(name, _BAND_COLOURS[len(colours) % len(_BAND_COLOURS)])
                ax.broken_barh([(start, max(end - start, 1e-9))], (row - 0.4, 0.8), color=colour)
        ax.set_yticks(range(len(bands)), [b[0] for b in bands], fontsize=8)
        ax.set_ylim(len(bands) - 0.5, -0.5)
        ax.set_ylabel("states", fontsize=9)
        handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colours.values()]
        ax.legend(handles, list(colours), fontsize=7, loc="upper left", bbox_to_anchor=(1.005, 1.0),
                  borderaxespad=0.0, title="state / mode", title_fontsize=7)
    axes[-1].set_xlabel("t [s] (rig time where the rig has one)")
    axes[-1].set_xlim(t_min, t_max)
    more = len(panels) - len(shown)
    fig.suptitle(title + (f"  ({more} more panels not shown: --signals to choose)" if more else ""))
    fig.savefig(out, dpi=110)
    renderer = fig.canvas.get_renderer()
    boxes = [(ax.get_window_extent(renderer), ax.get_legend().get_window_extent(renderer)) for ax in axes]
    title_box = fig._suptitle.get_window_extent(renderer)
    drawn = {"lines": len(lines), "samples": int(sum(t.size for t, _ in lines)),
             "panels": [ax.get_ylabel() for ax in axes],
             "legends": [[text.get_text() for text in ax.get_legend().get_texts()] for ax in axes],
             "xlim": tuple(float(x) for x in axes[-1].get_xlim()), "span": (float(t_min), float(t_max)),
             "legends_outside": all(legend.x0 >= panel.x1 for panel, legend in boxes),
             "title_clear": all(title_box.y0 >= panel.y1 for panel, _ in boxes)}
    plt.close(fig)
    return drawn
