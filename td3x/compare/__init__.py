"""The paper's comparison, reproducible: every planner on one problem set, scored by the same code.

The paper reports that its improved TD3 cut the executed trajectory time against RRT (-57.03%),
manual teaching (-22.94%), plain TD3 (-26.05%) and SAC (-20.5%). This package re-runs that
comparison on a fixed, saved problem set, and every trajectory, whoever produced it, is judged by
`td3x.evaluation.scoring.score_trajectory` (the env's own forward kinematics, distances and
success tests). The planners are a registry (`td3x.compare.registry`): the learners
(`td3x.compare.learners`: td3x, TD3, brax SAC and PPO) and the geometric planners
(`td3x.compare.geometric`: RRT-Connect + TOPP-RA, manual teaching, td3x's path + TOPP-RA).
`td3x.compare.comparison.run_comparison` runs them; `td3x.compare.results` writes and reuses
what they measured; `td3x.compare.tables` makes the statistics and the report.
"""
