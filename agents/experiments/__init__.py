"""The experiment commands, built on the environment, the estimators and the policies: the paper's
simulation against the Cramér-Rao bound (``coop-auv reproduce-paper``: :mod:`agents.experiments.reproduce`),
EKF and MHE across conditions (``coop-auv sweep``: :mod:`agents.experiments.sweep`), seeded datasets
(``coop-auv record``: :mod:`agents.experiments.record`), and the figures (:mod:`agents.experiments.plots`).
"""
