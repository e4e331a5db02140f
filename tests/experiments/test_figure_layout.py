"""Figures keep their titles and labels inside (handbus.experiments.figure_layout, issue 18.4).

Every experiment's figure goes through save_figure, and tests/experiments/conftest.py makes
a text left outside an error, so each experiment's end-to-end test checks its own figure;
here: the measurement itself, the fitting, and the grasp-under-slip figure that was cut."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import pytest  # noqa: E402

from handbus.experiments import figure_layout  # noqa: E402
from handbus.experiments import grasp_under_slip as gus  # noqa: E402
from handbus.experiments.figure_layout import FigureLayoutError, fit_texts, save_figure, texts_outside  # noqa: E402

TITLE = ("grasp-under-slip (first paper, Figs. 8-9): eq. 12 + Fig. 7 PI servo on the emulated rig\n"
         "m = 0.2 kg, mu = 0.4, Fi = 1 N, k = 8, table 30 mm down (shaded)")


def _narrow_figure(title: str = TITLE):
    fig, ax = plt.subplots(figsize=(6.2, 4.0))
    ax.plot([0.0, 1.0], [0.0, 1.0])
    ax.set_xlabel("time from the start of the table move [s]")
    fig.suptitle(title, fontsize=11)
    fig.set_dpi(110)
    return fig


def test_a_title_wider_than_the_figure_is_found_on_both_edges():
    fig = _narrow_figure()
    fig.tight_layout()
    outside = texts_outside(fig)
    plt.close(fig)
    assert len(outside) == 1 and "grasp-under-slip" in outside[0]
    assert "left by" in outside[0] and "right by" in outside[0]


def test_fitting_wraps_the_title_at_words_and_keeps_its_line_breaks():
    fig = _narrow_figure()
    assert fit_texts(fig) == []
    text = fig._suptitle.get_text()
    plt.close(fig)
    assert text.replace("\n", " ").split() == TITLE.replace("\n", " ").split()     # every word, in order
    assert text.count("\n") > TITLE.count("\n") and "m = 0.2 kg" in text.split("\n")[-1] + text


def test_a_text_that_cannot_fit_is_named_and_raises_when_strict(tmp_path, caplog):
    # one unbreakable word far wider than the figure: wrapping cannot help, shrinking six
    # times (0.9^6 = 0.53) not enough
    word = "x" * 400
    path = save_figure(_narrow_figure(word), tmp_path / "warned.png", strict=False)
    assert path.is_file() and "text outside the figure" in caplog.text and "'xxxx" in caplog.text
    with pytest.raises(FigureLayoutError, match="strict.png: text outside the figure: 'x+': out at the left"):
        save_figure(_narrow_figure(word), tmp_path / "strict.png", strict=True)


def test_the_experiment_tests_run_strict():
    assert figure_layout.STRICT is True


@pytest.mark.parametrize("accelerations", [(0.3,), (0.3, 2.0)])
def test_the_grasp_under_slip_figure_keeps_its_title_inside_with_one_or_two_columns(accelerations, tmp_path,
                                                                                    monkeypatch):
    from test_exp_grasp_under_slip import PAPER, _trace

    traces = []
    for a in accelerations:
        trace = _trace()
        trace.acceleration = a
        traces.append(trace)
    seen = []
    real = figure_layout.fit_texts

    def measured(fig, **kw):
        left = real(fig, **kw)
        seen.append((left, texts_outside(fig), fig._suptitle.get_text()))
        return left

    monkeypatch.setattr(figure_layout, "fit_texts", measured)
    path = gus.plot(traces, PAPER, tmp_path / "grasp-under-slip.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (left, outside, title), = seen
    assert left == [] and outside == []
    assert title.startswith("grasp-under-slip") and "table 30 mm down" in title
