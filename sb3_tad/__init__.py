"""sb3-tad: Task Aware Dreamer (TAD) for Stable-Baselines3.

``TAD`` is an SB3 off-policy algorithm; ``Dreamer`` (no task term, no reward input) and
``DreamerWithReward`` ("Dreamer w/ r": reward input only) are the same class with other defaults; ``PlaNet`` learns the same world model and plans in it (CEM) instead of
learning an actor.
"""

from sb3_tad.planet import PlaNet, PlanetPolicy
from sb3_tad.policies import TADPolicy
from sb3_tad.tad import TAD, Dreamer, DreamerWithReward, VecRewardObservation

__all__ = ["TAD", "Dreamer", "DreamerWithReward", "PlaNet", "PlanetPolicy", "TADPolicy", "VecRewardObservation"]
