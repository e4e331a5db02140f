"""Every figure an experiment test renders must have its titles and labels inside it: the
figures' saver raises instead of warning (handbus.experiments.figure_layout)."""

from __future__ import annotations

import pytest

from handbus.experiments import figure_layout, runner


@pytest.fixture(scope="session", autouse=True)
def figures_must_fit():
    # session scope: the module-scoped runs (compare's, wall-push's) render under it too
    before = figure_layout.STRICT
    figure_layout.STRICT = True
    yield
    figure_layout.STRICT = before


@pytest.fixture
def rig_never_opened(monkeypatch):
    """Fails the test if anything tries to build the emulated rig (i.e. move something)."""
    calls = []

    async def refuse(**kw):
        calls.append(kw)
        raise AssertionError(f"open_rig called with {kw}: bad input must be refused before that")

    monkeypatch.setattr(runner, "open_rig", refuse)
    return calls
