"""Aerial-manipulator model: parameters, kinematics, dynamics (pure numpy)."""

from companion.model.dynamics import (
    BASE_PARAMETERS,
    N_BASE,
    ModelTerms,
    VelocityRefModel,
    base_parameters,
    loop_gains,
    regressor,
    rigid_mass_matrix_mu,
    rigid_terms_q,
    zero_pose_inertia,
)
from companion.model.kinematics import (
    body_to_world,
    forward_kinematics,
    jacobian,
    transform,
    transform_dot,
    world_to_body,
    yaw_rotation,
)
from companion.model.params import GRAVITY, ModelParams

__all__ = [
    "BASE_PARAMETERS",
    "GRAVITY",
    "N_BASE",
    "ModelParams",
    "ModelTerms",
    "VelocityRefModel",
    "base_parameters",
    "body_to_world",
    "forward_kinematics",
    "jacobian",
    "loop_gains",
    "regressor",
    "rigid_mass_matrix_mu",
    "rigid_terms_q",
    "transform",
    "transform_dot",
    "world_to_body",
    "yaw_rotation",
    "zero_pose_inertia",
]
