"""td3x.compare.tables: the statistics, reductions and tables on hand-made scores."""

import math

import pytest

from td3x.compare import tables as compare_tables


def _score(success: bool, time_s: float = math.nan, collision: bool = False) -> dict:
    return {"success": success, "collision": collision, "execution_time_s": time_s}


# td3x: 2 seeds x 3 problems; rrt: 1 seed x 3 problems. Hand-computed below.
OURS = [
    [_score(True, 1.0), _score(True, 2.0), _score(False)],
    [_score(True, 3.0), _score(False), _score(False, collision=True)],
]
RRT = [[_score(True, 4.0), _score(False), _score(True, 5.0)]]


def test_aggregate_is_mean_and_std_over_seeds_of_the_per_seed_means():
    stats = compare_tables.aggregate(OURS)
    assert stats["num_problems"] == 3 and stats["num_seeds"] == 2 and stats["num_success"] == 3
    # success per seed 2/3 and 1/3: mean 1/2, population std 1/6.
    assert stats["success_rate"].mean == pytest.approx(0.5)
    assert stats["success_rate"].std == pytest.approx(1 / 6)
    # execution time over successes per seed: (1 + 2) / 2 = 1.5 and 3.0 -> 2.25 +- 0.75.
    assert stats["execution_time_s"].mean == pytest.approx(2.25)
    assert stats["execution_time_s"].std == pytest.approx(0.75)
    assert stats["collision_rate"].mean == pytest.approx(1 / 6)


def test_a_success_only_metric_skips_seeds_without_a_success():
    stats = compare_tables.aggregate([[_score(True, 2.0)], [_score(False)]])
    assert stats["execution_time_s"] == compare_tables.Stat(2.0, 0.0, 1)
    assert stats["success_rate"].mean == pytest.approx(0.5)


def test_reduction_uses_only_problems_both_solved():
    assert compare_tables.solved_times(OURS) == {
        0: 2.0,
        1: 2.0,
    }  # problem 0: mean of seeds 1.0, 3.0
    r = compare_tables.execution_time_reduction(OURS, RRT, "rrt")
    # Problem 1 only td3x solved, problem 2 only RRT: both are left out.
    assert r.problems == (0,)
    assert r.time_s == pytest.approx(2.0) and r.baseline_time_s == pytest.approx(4.0)
    assert r.percent == pytest.approx(-50.0)
    assert r.paper_percent == -57.03


def test_reduction_without_a_common_solved_problem_is_nan():
    r = compare_tables.execution_time_reduction(OURS, [[_score(False)] * 3], "sac")
    assert r.problems == () and math.isnan(r.percent) and r.paper_percent == -20.5


def test_tables_print_the_numbers():
    text = compare_tables.report_markdown({"td3x": OURS, "rrt": RRT})
    ours_row = next(line for line in text.splitlines() if line.startswith("| td3x |"))
    assert "| 2 | 3 | 0.5 ± 0.167 |" in ours_row and "2.25 ± 0.75 (n=3)" in ours_row
    metric_row, reduction_row = [line for line in text.splitlines() if line.startswith("| RRT")]
    assert "| 1 | 3 | 0.667 ± 0 | n/a | 0 ± 0 | 4.5 ± 0 (n=2) |" in metric_row  # no success_eq17
    assert "| 1/3 | 2 | 4 | -50.00% | -57.03% |" in reduction_row


def test_report_without_td3x_says_so_instead_of_an_empty_table():
    text = compare_tables.report_markdown({"rrt": RRT})
    assert "| td3x vs |" not in text and "no td3x row" in text
