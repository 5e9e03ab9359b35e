"""Gymnasium environments of the dissertation's tasks (registered on import)."""

from gymnasium.envs.registration import register, registry

from safe_explore.envs.quadrotor2d import (
    Quadrotor2DEnv,
    QuadrotorParams,
    quadrotor_interval_model,
    quadrotor_linear_model,
    quadrotor_true_step,
)

if "safe_explore/Quadrotor2D-v0" not in registry:
    register(id="safe_explore/Quadrotor2D-v0",
             entry_point="safe_explore.envs.quadrotor2d:Quadrotor2DEnv")

__all__ = ["Quadrotor2DEnv", "QuadrotorParams", "quadrotor_interval_model",
           "quadrotor_linear_model", "quadrotor_true_step"]
