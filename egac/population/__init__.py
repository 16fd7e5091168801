"""Population training: K members of a sweep trained in one process (issue 12).

:func:`train_population` (trainer.py) is the entry point: configs and run dirs in, one
:class:`~egac.trainer.TrainResult` or :class:`~egac.trainer.NonFiniteError` per member
out; :func:`check_population` says whether configs can share a population
(:data:`MEMBER_KEYS`). What is not done yet is listed in egac/population/trainer.py's
docstring.
"""

from egac.population.trainer import (
    MEMBER_KEYS,
    PopulationTrainer,
    check_population,
    resume_checkpoints,
    train_population,
)

__all__ = ["MEMBER_KEYS", "PopulationTrainer", "check_population", "resume_checkpoints",
           "train_population"]
