"""Section 5, experiment 3: the first paper's table experiment, minimum grasp force vs margin."""

from __future__ import annotations

from handbus.rig_validation import slip_threshold as st


def test_slips_at_the_minimum_force_and_holds_with_margin(tmp_path):
    result = st.run(tmp_path)
    failed = [c.describe() for c in result.checks if not c.passed]
    assert not failed, "\n".join(failed)
    assert (tmp_path / "slip_threshold.png").read_bytes()[:4] == b"\x89PNG"
    n = result.numbers
    for a in st.ACCELERATIONS:
        assert n[f"minimum@{a:g}"]["force_over_minimum"] <= 1.0 < n[f"just_above@{a:g}"]["force_over_minimum"]
        assert n[f"margin@{a:g}"]["force_over_minimum"] > 1.4
        assert abs(n[f"margin@{a:g}"]["table_travel_mm"] - 1000 * st.TABLE_DROP_M) < 0.01
