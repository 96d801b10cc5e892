"""Accuracy: the predicted uncertainty of every feature and the budget it must meet.

Registration through the tooling spheres and the per-feature figures (:mod:`.uncertainty`, which
offers every name of its parts: :mod:`.chain`, the chain and its :class:`Accuracy`;
:mod:`.registration`, the stations' registrations linearised, many programs at once;
:mod:`.linearised` and :mod:`.montecarlo`, the two paths; :mod:`.network`, the ``nominal`` and
``network`` strategies; :mod:`.quantile`, the 95 % radius). Planning the fewest stations that meet
a budget (:mod:`.budget`, the planning loop, which offers every name of its parts:
:mod:`.budget_floor`, the proven floor; :mod:`.budget_assess`, assessing a program;
:mod:`.budget_repair`, repair by greedy insertions).

May import: :mod:`lrplan.model`, :mod:`lrplan.visibility`, :mod:`lrplan.solve` and below.
"""
