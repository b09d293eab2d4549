"""Biped models of the seed thesis (P. Seiwald, TU München 2015): the single-rigid-body models
of the humanoid LOLA in the front (V, YZ) and side (S, XZ) plane, their contact law, kinematics,
parameter tables and IMU preprocessing.

Modules: ``params`` (appendix F), ``contact`` (appendix C), ``kinematics`` (appendix B),
``dynamics`` (section 2.2–2.4, appendix D), ``imu`` (appendix E); the estimator (sections
3.2–3.3, chapter 5): ``config`` (its configuration, parameters and presets), ``steps`` (its
inputs from a log's arrays) and ``estimator`` (the model, re-exporting the other two).
"""
