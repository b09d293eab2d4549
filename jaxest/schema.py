"""The log contract's tables (``docs/LOG_FORMAT.md``): one definition of each message's
fields, the stance switches the plan carries, and LOLA's robot parameters.

A leaf module (no jax, no numpy): the readers and writers (:mod:`jaxest.io`), the gait
generator (:mod:`jaxest.sim.gait`), the estimator's robot (:mod:`jaxest.biped.params`) and
the pipeline all take these from here, so a field is added in one place.
"""

from __future__ import annotations

#: Robot parameters of thesis table F.1 (LOLA), SI units, keyed as in the ``jaxest.robot``
#: metadata record: mass [kg], theta_V/theta_S [kg m^2], g [m/s^2], b1, b2, l1, l2, u, v, w [m].
LOLA_ROBOT: dict[str, float] = {
    "mass": 60.885,
    "theta_V": 10.66,
    "theta_S": 10.66,
    "g": 9.81,
    "b1": 0.110,
    "b2": 0.110,
    "l1": 0.235,
    "l2": 0.045,
    "u": -0.105,
    "v": 0.0,
    "w": 0.038,
}

#: Optional ``jaxest.robot`` keys beyond LOG_FORMAT.md's (a reader may accept more): the
#: contact law of thesis table F.2, stiffness ``c_cont`` [N/m], damping ``d_cont`` [N s/m]
#: and friction coefficient ``mu0`` [-], each positive; absent keys keep table F.2's values.
CONTACT_ROBOT_KEYS: tuple[str, ...] = ("c_cont", "d_cont", "mu0")

Fields = tuple[tuple[str, int], ...]  # (field name, length); length 0 means a JSON number

PLAN_FIELDS: Fields = (
    ("com_position", 3),
    ("com_velocity", 3),
    ("com_acceleration", 3),
    ("right_foot_position", 3),
    ("right_foot_velocity", 3),
    ("left_foot_position", 3),
    ("left_foot_velocity", 3),
    ("torso_tilt", 2),
    ("torso_tilt_rate", 2),
    ("torso_tilt_acceleration", 2),
    ("torso_yaw", 0),
    ("foot_tilt_correction", 4),
    ("foot_tilt_correction_rate", 4),
    ("foot_height_correction", 2),
)
IMU_FIELDS: Fields = (("orientation", 4), ("angular_velocity", 3), ("linear_acceleration", 3))
WRENCH_FIELDS: Fields = (("force", 3), ("torque", 3))
TRUTH_FIELDS: Fields = (
    ("x_V", 6),
    ("x_S", 6),
    ("com_position", 3),
    ("com_velocity", 3),
    ("external_force", 3),
)
ESTIMATE_FIELDS: Fields = (
    ("x_V", 6),
    ("x_S", 6),
    ("P_V_diag", 6),
    ("P_S_diag", 6),
    ("com_position", 3),
    ("com_velocity", 3),
)

#: The stance switches of the plan as per-step arrays (the gait generator's and the
#: estimator's form of the log's ``/plan`` ``stance_switch`` entries): ``switch`` (bool, a
#: switch happens at this step), ``switch_shift`` [m] (the new stance foot's position in the
#: old T, x and y) and ``switch_yaw`` [rad] (its yaw relative to the old T). Lengths as in
#: :data:`Fields`; ``switch`` is the one boolean.
SWITCH_FIELDS: Fields = (("switch", 0), ("switch_shift", 2), ("switch_yaw", 0))


def plan_shapes() -> dict[str, tuple[int, ...]]:
    """Per-step shape of every plan array (:data:`PLAN_FIELDS` and :data:`SWITCH_FIELDS`):
    ``()`` for a number, ``(k,)`` for a vector of k."""
    return {name: (k,) if k else () for name, k in (*PLAN_FIELDS, *SWITCH_FIELDS)}
