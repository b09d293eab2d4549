"""Simulation: the gait generator (``gait``: LIPM walking plans, scenarios, disturbances) and
the 3-D single-rigid-body simulator (``simulate``: sensors and ground truth for synthetic
logs). Independent of the estimator's planar models, which never import this package; it
uses the biped's parameter tables and contact law (:mod:`jaxest.biped.params`,
:mod:`jaxest.biped.contact`).
"""
