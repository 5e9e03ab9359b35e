"""Gymnasium environments of the dissertation's tasks (registered on import)."""

from gymnasium.envs.registration import register, registry

from safe_explore.envs.cluttered_mav import ClutteredMAVEnv, ClutteredMAVParams
from safe_explore.envs.f16 import F16AltitudeEnv
from safe_explore.envs.mav_corridor import CorridorParams, MAVCorridorEnv
from safe_explore.envs.maze import MazeLayout, ParrRussellMazeEnv, default_layout, random_layout
from safe_explore.envs.quadrotor2d import (
    Quadrotor2DEnv,
    QuadrotorParams,
    quadrotor_interval_model,
    quadrotor_linear_model,
    quadrotor_true_step,
)
from safe_explore.envs.safety_gym import FromSafetyGymnasium, SafetyGymnasiumAdapter
from safe_explore.envs.scenarios import (
    ClutteredMAVScenario,
    F16Scenario,
    QuadrotorScenario,
    edge_mav_scenarios,
    f16_vertex_scenarios,
    tight_quadrotor_scenarios,
)

if "safe_explore/Quadrotor2D-v0" not in registry:
    register(id="safe_explore/Quadrotor2D-v0",
             entry_point="safe_explore.envs.quadrotor2d:Quadrotor2DEnv")

if "safe_explore/Quadrotor2DContinuous-v0" not in registry:
    register(id="safe_explore/Quadrotor2DContinuous-v0",
             entry_point="safe_explore.envs.quadrotor2d:Quadrotor2DEnv",
             kwargs={"continuous": True})

if "safe_explore/F16Altitude-v0" not in registry:
    register(id="safe_explore/F16Altitude-v0", entry_point="safe_explore.envs.f16:F16AltitudeEnv")

if "safe_explore/ClutteredMAV-v0" not in registry:
    register(id="safe_explore/ClutteredMAV-v0",
             entry_point="safe_explore.envs.cluttered_mav:ClutteredMAVEnv")

if "safe_explore/MAVCorridor-v0" not in registry:
    register(id="safe_explore/MAVCorridor-v0",
             entry_point="safe_explore.envs.mav_corridor:MAVCorridorEnv")

if "safe_explore/ParrRussellMaze-v0" not in registry:
    register(id="safe_explore/ParrRussellMaze-v0",
             entry_point="safe_explore.envs.maze:ParrRussellMazeEnv")

__all__ = ["ClutteredMAVEnv", "ClutteredMAVParams", "ClutteredMAVScenario",
           "CorridorParams", "F16AltitudeEnv", "F16Scenario", "FromSafetyGymnasium",
           "MAVCorridorEnv", "MazeLayout", "ParrRussellMazeEnv", "Quadrotor2DEnv",
           "QuadrotorParams", "QuadrotorScenario", "SafetyGymnasiumAdapter",
           "default_layout", "edge_mav_scenarios", "f16_vertex_scenarios",
           "quadrotor_interval_model", "quadrotor_linear_model", "quadrotor_true_step",
           "random_layout", "tight_quadrotor_scenarios"]
