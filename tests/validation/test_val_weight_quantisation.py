"""Section 5, experiment 2: the weight felt as friction (f = m g) and Fx's 25/4096 N steps."""

from __future__ import annotations

import numpy as np

from handbus.rig_validation import weight_quantisation as wq


def test_weight_is_felt_and_fx_is_quantised(tmp_path):
    result = wq.run(tmp_path)
    failed = [c.describe() for c in result.checks if not c.passed]
    assert not failed, "\n".join(failed)
    assert len(result.checks) == 1 + 7 * len(wq.BOARDS)
    assert (tmp_path / "weight_quantisation.png").read_bytes()[:4] == b"\x89PNG"
    for board in wq.BOARDS:
        levels = [level["centre_N"] for level in result.numbers[board]["levels"]]
        # the hanging object's half weight, on levels 25/4096 N apart
        assert abs(np.median(levels) - result.numbers["m_g_N"] / 2) < 0.05
        assert np.allclose(np.diff(levels) / (25 / 4096), np.rint(np.diff(levels) / (25 / 4096)), atol=0.1)


def test_pairing_finds_only_whole_quanta_and_would_catch_a_fraction():
    q = 25 / 4096
    record = wq.BoardRecord(counts=[(100, 5, 5, 5, 5, 5), (101, 5, 5, 5, 5, 5), (99, 6, 5, 5, 5, 5),
                                    (103, 5, 5, 5, 5, 5)],
                            fx=[1.0, 1.0 + q, 0.5, 1.0 + 3 * q + 1e-6])
    k, residual = wq.quantisation_pairs(record, q)
    assert k.tolist() == [1.0, 3.0]      # the sample with gauge 1 changed is not paired
    assert abs(residual[0]) < 1e-15 and abs(residual[1] - 1e-6) < 1e-12


def test_levels_split_at_gaps_of_half_a_quantum():
    q = 25 / 4096
    values = np.array([0.0, 1e-4, q, q + 2e-4, 3 * q])
    found = wq.levels(values, q)
    assert [n for _, _, n in found] == [2, 2, 1]
    assert abs(found[1][1] - 2e-4) < 1e-12
