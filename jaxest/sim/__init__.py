"""Simulation: the gait generator (``gait``: LIPM walking plans, scenarios, disturbances) and
the 3-D single-rigid-body simulator (``simulate``: the controller, the integration and the
synthetic log with ground truth; ``body``: the body's kinematics, contact and equations of
motion; ``sensors``: the IMU and force sensors). Independent of the estimator's planar
models, which never import this package; it uses the biped's parameter tables and contact law
(:mod:`jaxest.biped.params`, :mod:`jaxest.biped.contact`).
"""
