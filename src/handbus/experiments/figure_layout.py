"""Every experiment's figure is saved through `save_figure`: its titles and labels fit inside it.

Why: matplotlib's tight_layout moves the axes so that their labels fit, but it does not
shorten a text wider than the figure: a centred suptitle wider than a one-column figure was
cut at both edges (grasp-under-slip with one acceleration: "rasp-under-slip ... on the
emulated ri"). So before the layout, every title and axis label wider than the figure is
wrapped at word boundaries (its own line breaks kept), and after it the rendered extent of
every visible text (titles, labels, tick labels, legends, annotations, free text) is
compared with the figure; a text still outside has its font reduced and the layout redone.

Whatever then remains outside is named: `texts_outside` says which text and by how much.
In production `save_figure` saves anyway and logs a warning (a run is not lost for a label);
with ``strict`` (tests/experiments/conftest.py sets STRICT) it raises FigureLayoutError, so
each experiment's test that renders its figure also checks it.
"""

from __future__ import annotations

import logging
import textwrap
from pathlib import Path

from handbus.errors import HandbusError

__all__ = ["FigureLayoutError", "STRICT", "fit_texts", "save_figure", "texts_outside"]

log = logging.getLogger(__name__)

#: Raise instead of warning when a text stays outside the figure (the test suite sets it).
STRICT = False
#: How close to the figure's edge a text may come (pixels at the saving dpi).
EDGE_MARGIN_PX = 2.0
#: Font reductions tried on a text that still does not fit, and the factor of each.
SHRINK_STEPS = 6
SHRINK_FACTOR = 0.9


class FigureLayoutError(HandbusError):
    """A figure's text does not fit inside the figure (texts_outside names it)."""


def _shown(texts) -> list:
    """The visible, non-empty ones, each once (the suptitle is also one of fig.texts)."""
    seen, out = set(), []
    for t in texts:
        if id(t) not in seen and t.get_visible() and t.get_text().strip():
            seen.add(id(t))
            out.append(t)
    return out


def _drawn_tick_labels(axis) -> list:
    """The tick labels matplotlib draws: those of the ticks inside the view interval
    (Axis._update_ticks, what Axis.draw uses; the labels of ticks beyond it keep stale
    positions and are not drawn)."""
    labels = []
    for tick in axis._update_ticks():
        labels += [tick.label1, tick.label2]
    return labels


def _visible_texts(fig) -> list:
    """Every text the figure draws: its own texts, suptitle and legends; per axes its titles,
    axis labels, offset texts, drawn tick labels, legend and free texts (annotations)."""
    texts = list(fig.texts) + ([fig._suptitle] if fig._suptitle is not None else [])
    for legend in fig.legends:
        texts += list(legend.get_texts()) + [legend.get_title()]
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        texts += [ax.title, ax._left_title, ax._right_title, *ax.texts]
        if ax.axison:
            for axis in (ax.xaxis, ax.yaxis):
                if axis.get_visible():
                    texts += [axis.label, axis.get_offset_text(), *_drawn_tick_labels(axis)]
        legend = ax.get_legend()
        if legend is not None and legend.get_visible():
            texts += list(legend.get_texts()) + [legend.get_title()]
    return _shown(texts)


def _wrappable(fig):
    """The texts that may be re-wrapped: the suptitle, free figure text, axes titles and axis labels."""
    texts = list(fig.texts)
    if fig._suptitle is not None:
        texts.append(fig._suptitle)
    for ax in fig.axes:
        texts += [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label]
    return _shown(texts)


def _rewrap(text, width_px: float, room_px: float) -> bool:
    """Wrap ``text`` so it is about ``room_px`` wide (it is ``width_px``); False when it cannot."""
    lines = text.get_text().split("\n")
    longest = max(len(line) for line in lines)
    chars = int(longest * room_px / width_px * 0.95)
    if chars < 8 or chars >= longest:
        return False
    wrapped = "\n".join(textwrap.fill(line, chars, break_long_words=False) if len(line) > chars else line
                        for line in lines)
    if wrapped == text.get_text():
        return False
    text.set_text(wrapped)
    return True


def texts_outside(fig, margin_px: float = EDGE_MARGIN_PX) -> list[str]:
    """Every visible text of ``fig`` whose rendered extent leaves the figure, with how far (px)."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    box = fig.bbox
    outside = []
    for t in _visible_texts(fig):
        bb = t.get_window_extent(renderer)
        over = {"left": box.x0 + margin_px - bb.x0, "right": bb.x1 - (box.x1 - margin_px),
                "bottom": box.y0 + margin_px - bb.y0, "top": bb.y1 - (box.y1 - margin_px)}
        cut = {side: px for side, px in over.items() if px > 0.0}
        if cut:
            where = ", ".join(f"{side} by {px:.0f} px" for side, px in cut.items())
            first = t.get_text().strip().splitlines()[0]
            outside.append(f"{first[:60]!r}: out at the {where}")
    return outside


def fit_texts(fig, *, layout=None, margin_px: float = EDGE_MARGIN_PX) -> list[str]:
    """Wrap the texts wider than the figure, lay out (``layout(fig)``, default tight_layout),
    shrink what still leaves it; returns what is left outside (empty when all fits)."""
    layout = layout if layout is not None else (lambda f: f.tight_layout())
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    room = fig.bbox.width - 2.0 * margin_px
    for t in _wrappable(fig):
        for _ in range(4):
            width = t.get_window_extent(renderer).width
            if width <= room or not _rewrap(t, width, room):
                break
    layout(fig)
    outside = texts_outside(fig, margin_px)
    for _ in range(SHRINK_STEPS):
        if not outside:
            break
        renderer = fig.canvas.get_renderer()
        for t in _visible_texts(fig):
            bb = t.get_window_extent(renderer)
            if bb.x0 < fig.bbox.x0 + margin_px or bb.x1 > fig.bbox.x1 - margin_px or \
                    bb.y0 < fig.bbox.y0 + margin_px or bb.y1 > fig.bbox.y1 - margin_px:
                t.set_fontsize(t.get_fontsize() * SHRINK_FACTOR)
        layout(fig)
        outside = texts_outside(fig, margin_px)
    return outside


def save_figure(fig, path: Path, *, dpi: float = 110, layout=None, strict: bool | None = None) -> Path:
    """Fit every text inside ``fig`` (fit_texts), save it to ``path`` and close it. A text
    still outside: FigureLayoutError with ``strict`` (default STRICT), else a warning."""
    import matplotlib.pyplot as plt

    path = Path(path)
    fig.set_dpi(dpi)                     # the extents are measured at the dpi the file gets
    outside = fit_texts(fig, layout=layout)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    if outside:
        message = f"{path.name}: text outside the figure: " + "; ".join(outside)
        if STRICT if strict is None else strict:
            raise FigureLayoutError(message)
        log.warning("%s", message)
    return path
