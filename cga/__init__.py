"""cga: the 1D-Up conformal geometric algebra G(4,0) in JAX, and camera poses as motors.

Conventions (pinned by ``tests/cga``):

- G(4,0): ``e1..e4`` square to ``+1``; ``e4`` is the paper's origin vector ``e``.
- Multivectors ``(*batch, 16)``: ``1 e1 e2 e3 e4 e12 e13 e14 e23 e24 e34 e123 e124 e134 e234 e1234``.
- Motors ``(*batch, 8)``: ``[1, e12, e13, e14, e23, e24, e34, e1234]`` (the paper's order).
- Quaternions ``(w, x, y, z)``, unit, scalar first, active:
  ``R v R~ == scipy Rotation.from_quat([x, y, z, w]).apply(v)``.
- Poses camera-to-world; motor ``M = T_t R``, ``T_t = (lam + t e4) / sqrt(lam^2 + |t|^2)``;
  ``up`` is the paper's ``h`` and ``down`` its closed-form inverse.
- Bivectors ``(*batch, 6)``: ``e12 e13 e14 e23 e24 e34``; ``exp``/``log`` are the plain exponential series and
  its principal inverse, ``interpolate`` the geodesic and ``mean`` the weighted mean on ``Spin(4)``.

Every function is pure, takes leading batch axes, keeps float32/float64, and works under ``jit``,
``vmap`` and ``grad``.
"""

from cga.algebra import (
    BLADE_NAMES,
    CAYLEY_TABLE,
    EVEN_CAYLEY_TABLE,
    MOTOR_BLADE_NAMES,
    geometric_product,
    grade,
    reverse,
)
from cga.conformal import down, up
from cga.manifold import align, exp, interpolate, log, mean
from cga.motor import Motor
from cga.pose import motor_from_pose, pose_from_motor, validate_pose
from cga.versors import (
    canonical_quaternion,
    matrix_from_rotor,
    quaternion_from_matrix,
    quaternion_from_rotor,
    quaternion_product,
    rotor_from_matrix,
    rotor_from_quaternion,
    translator,
)

__all__ = [
    "BLADE_NAMES",
    "CAYLEY_TABLE",
    "EVEN_CAYLEY_TABLE",
    "MOTOR_BLADE_NAMES",
    "Motor",
    "align",
    "canonical_quaternion",
    "down",
    "exp",
    "geometric_product",
    "grade",
    "interpolate",
    "log",
    "matrix_from_rotor",
    "mean",
    "motor_from_pose",
    "pose_from_motor",
    "quaternion_from_matrix",
    "quaternion_from_rotor",
    "quaternion_product",
    "reverse",
    "rotor_from_matrix",
    "rotor_from_quaternion",
    "translator",
    "up",
    "validate_pose",
]
