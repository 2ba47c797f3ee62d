import numpy as np
import pytest

from planners import paper
from service.cli import main


def test_table2_is_recomputed_from_the_geometry():
    rows = {r.case: r for r in paper.table2()}
    expected = {"Case 1": (0, 200), "Case 2": (45, 170.71), "Case 3 (path 1)": (33.69, 165.14),
                "Case 3 (path 2)": (18.43, 158.11)}
    for case, (angle, length) in expected.items():
        assert rows[case].angle_deg == pytest.approx(angle, abs=0.005)
        assert rows[case].length_cm == pytest.approx(length, abs=0.005)


def test_table3_staircases_end_at_the_destinations():
    printed_angles = {"B1": 63.43, "B2": 21.80, "B3": 56.30, "B4": 18.43}  # B4 corrected
    for row in paper.table3():
        x, y = row.destination
        assert row.beta_deg == pytest.approx(printed_angles[row.name], abs=0.011)
        assert row.a == pytest.approx(np.hypot(x, y) / 5, abs=1e-12)
        assert (row.c, row.b) == pytest.approx((x / 5, y / 5), abs=1e-12)
        assert np.allclose(row.last_corner, row.destination, atol=1e-9)
        assert np.allclose(row.integrated_end, row.destination, atol=1e-6)


def test_mecaplan_paper_prints_both_tables(capsys):
    main(["paper"])
    out = capsys.readouterr().out
    assert "Table 2" in out and "Table 3" in out and "158.11" in out and "18.43" in out
