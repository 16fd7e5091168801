"""Population training: K members of a sweep trained in one process (issue 12).

:func:`train_population` (trainer.py) is the entry point; what is not done yet is listed
in egac/population/trainer.py's docstring.
"""

from egac.population.trainer import train_population

__all__ = ["train_population"]
