"""handctl compare says why a controller dropped an object (issue 13: the table said DROP,
not why): lost contact, force limit, too little force or slip, from hand-made traces whose
cause is known, and the reason in both tables."""

from __future__ import annotations

import numpy as np
import pytest

from handbus.experiments.compare import objects_table, summarise, summary_table
from handbus.experiments.drop_reason import drop_reason
from handbus.experiments.grasp_scenario import CaseTrace, GraspCase, case_metrics

CASE = GraspCase(0, 0.2, 0.4, 1.0, "pulse", 1.0)      # F_min = 0.2 g / 0.8 = 2.45 N
T = np.round(np.arange(-0.4, 2.0, 0.002), 6)


def _trace(force, reference, slip_rate=0.05, *, between_pads=True) -> CaseTrace:
    trace = CaseTrace("hand-made", CASE, pad_shear_stiffness=2e4)
    trace.t = list(T)
    trace.force = list(np.broadcast_to(force, T.shape))
    trace.reference = list(np.broadcast_to(reference, T.shape))
    trace.slip = list(np.minimum(np.clip(T - 0.5, 0.0, None) * slip_rate, 0.03))
    trace.speed = [0.0] * len(T)
    trace.end_on_table = True
    trace.end_between_pads = between_pads
    return trace


def _reason(trace: CaseTrace) -> str:
    return drop_reason(trace, case_metrics(trace))


def test_a_grasp_that_lets_go_is_lost_contact():
    force = np.where(T < 0.3, 3.0, 0.0)              # opened at 0.3 s, before the object slid (0.5 s)
    assert _reason(_trace(force, 3.0)).startswith("lost contact: the grasp force fell to 0.00 N at t = 0.30 s")


def test_an_object_out_of_the_pads_is_lost_contact():
    assert _reason(_trace(3.0, 3.0, between_pads=False)).startswith("lost contact: the object left the pads")


def test_a_reference_stuck_at_its_ceiling_while_sliding_is_the_force_limit():
    reference = np.where(T < 0.4, 1.0, 2.0)           # up to its 2 N ceiling, there while it slides
    force = np.where(T < 0.4, 1.0, 2.0)
    assert _reason(_trace(force, reference)).startswith("force limit: the reference stayed at its ceiling 2.00 N")


def test_a_grasp_below_the_minimum_that_never_rose_is_too_little_force():
    reference = np.where(T < 0.0, 1.0, 1.0 + 0.2 * np.clip(T, 0, None))   # rising, never at a ceiling for long
    assert _reason(_trace(1.5, reference)).startswith("too little force: peak 1.50 N < F_min 2.45 N")


def test_a_held_object_has_no_reason():
    trace = _trace(3.0, 3.0, slip_rate=0.0)
    trace.end_on_table = False
    assert drop_reason(trace, case_metrics(trace)) is None


def test_both_tables_name_the_reason():
    metrics = case_metrics(t := _trace(np.where(T < 0.3, 3.0, 0.0), 3.0))
    row = {"case": 0, **metrics, "drop_reason": drop_reason(t, metrics), "error": None}
    doc = {"controllers": [{"name": "flc", "paper": "fifth"}],
           "cases": [{**CASE.as_dict(), "min_force_N": CASE.min_force_N}],
           "results": {"flc": [row]}, "summary": {"flc": summarise([row])}}
    assert "DROP (lost contact)" in objects_table(doc)
    assert "1/1 (lost contact 1)" in summary_table(doc)
