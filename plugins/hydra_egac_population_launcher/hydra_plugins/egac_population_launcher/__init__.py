"""``hydra/launcher=population``: a whole egac sweep trained as populations in one process.

Hydra finds launchers in the ``hydra_plugins`` namespace package; the work is done in
:mod:`egac.population.sweep`.
"""
