"""Experiment tooling around the algorithm: rl_zoo3 glue and launchers (:mod:`~sb3_tad.experiments.zoo`),
per-split zero-shot evaluation (:mod:`~sb3_tad.experiments.evaluation`), the comparison grid
(:mod:`~sb3_tad.experiments.jobs`, :mod:`~sb3_tad.experiments.grid`, :mod:`~sb3_tad.experiments.report`),
figures (:mod:`~sb3_tad.experiments.plots`) and the demo (:mod:`~sb3_tad.experiments.demo`)."""
