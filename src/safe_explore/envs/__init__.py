"""Gymnasium environments of the dissertation's tasks (registered on import)."""

from gymnasium.envs.registration import register, registry

from safe_explore.envs.cluttered_mav import ClutteredMAVEnv, ClutteredMAVParams
from safe_explore.envs.f16 import F16AltitudeEnv
from safe_explore.envs.mav_corridor import CorridorParams, MAVCorridorEnv
from safe_explore.envs.maze import MazeLayout, ParrRussellMazeEnv, default_layout, random_layout
from safe_explore.envs.planar_quadrotor import (
    PlanarQuadrotorEnv,
    PlanarQuadrotorParams,
    PlanarQuadrotorScenario,
    planar_quadrotor_vertex_scenarios,
)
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

#: ``(id, entry point, kwargs)`` of every registered env; a ``…Continuous-v0`` id is its
#: task with ``continuous=True`` (a ``Box(-1, 1)`` normalised action space)
ENV_REGISTRATIONS: tuple[tuple[str, str, dict], ...] = (
    ("safe_explore/Quadrotor2D-v0", "safe_explore.envs.quadrotor2d:Quadrotor2DEnv", {}),
    ("safe_explore/Quadrotor2DContinuous-v0", "safe_explore.envs.quadrotor2d:Quadrotor2DEnv",
     {"continuous": True}),
    ("safe_explore/F16Altitude-v0", "safe_explore.envs.f16:F16AltitudeEnv", {}),
    ("safe_explore/F16AltitudeContinuous-v0", "safe_explore.envs.f16:F16AltitudeEnv",
     {"continuous": True}),
    ("safe_explore/ClutteredMAV-v0", "safe_explore.envs.cluttered_mav:ClutteredMAVEnv", {}),
    ("safe_explore/ClutteredMAVContinuous-v0",
     "safe_explore.envs.cluttered_mav:ClutteredMAVEnv", {"continuous": True}),
    ("safe_explore/MAVCorridor-v0", "safe_explore.envs.mav_corridor:MAVCorridorEnv", {}),
    ("safe_explore/MAVCorridorContinuous-v0", "safe_explore.envs.mav_corridor:MAVCorridorEnv",
     {"continuous": True}),
    ("safe_explore/ParrRussellMaze-v0", "safe_explore.envs.maze:ParrRussellMazeEnv", {}),
    ("safe_explore/PlanarQuadrotor-v0", "safe_explore.envs.planar_quadrotor:PlanarQuadrotorEnv",
     {}),
    ("safe_explore/PlanarQuadrotorContinuous-v0",
     "safe_explore.envs.planar_quadrotor:PlanarQuadrotorEnv",
     {"continuous": True, "backup_table": "full"}),
    ("safe_explore/PlanarQuadrotorSetpoint-v0",
     "safe_explore.envs.planar_quadrotor_setpoint:PlanarQuadrotorSetpointEnv", {}),
    ("safe_explore/RotorpyRoom-v0", "safe_explore.envs.rotorpy_room:RotorpyRoomEnv", {}),
    ("safe_explore/RotorpyRoomContinuous-v0", "safe_explore.envs.rotorpy_room:RotorpyRoomEnv",
     {"continuous": True}),
)

for _id, _entry, _kwargs in ENV_REGISTRATIONS:
    if _id not in registry:
        register(id=_id, entry_point=_entry, kwargs=dict(_kwargs))
del _id, _entry, _kwargs

__all__ = ["ENV_REGISTRATIONS", "ClutteredMAVEnv", "ClutteredMAVParams", "ClutteredMAVScenario",
           "CorridorParams", "F16AltitudeEnv", "F16Scenario", "FromSafetyGymnasium",
           "MAVCorridorEnv", "MazeLayout", "ParrRussellMazeEnv", "PlanarQuadrotorEnv",
           "PlanarQuadrotorParams", "PlanarQuadrotorScenario", "Quadrotor2DEnv",
           "QuadrotorParams", "QuadrotorScenario", "SafetyGymnasiumAdapter",
           "default_layout", "edge_mav_scenarios", "f16_vertex_scenarios",
           "planar_quadrotor_vertex_scenarios",
           "quadrotor_interval_model", "quadrotor_linear_model", "quadrotor_true_step",
           "random_layout", "tight_quadrotor_scenarios"]
