"""Task Distribution Relevance: exact for tabular distributions (:mod:`sb3_tad.tdr.exact`), estimated with learned
critics for the suite (:mod:`sb3_tad.tdr.estimate`), and the command line (``python -m sb3_tad.tdr``)."""

from sb3_tad.tdr.exact import (
    TabularTaskDistribution,
    policy_evaluation,
    sparse_goal_distribution,
    value_iteration,
    walker_posture_distribution,
)

__all__ = [
    "TabularTaskDistribution",
    "policy_evaluation",
    "sparse_goal_distribution",
    "value_iteration",
    "walker_posture_distribution",
]
