"""Risk perception: the range sensor, the knowledge map, and fatal cells of obstacle shapes
with a check of a map against the true geometry (docs/methods.md §1)."""

from safe_explore.perception.knowledge_map import FATAL, FREE, UNKNOWN, KnowledgeMap
from safe_explore.perception.sensor import RangeSensor, SensorReading, fatal_cells_of
from safe_explore.perception.shapes import (
    FatalCellCheck,
    check_fatal_cells,
    check_sensor,
    disc_sdf,
    polygon_sdf,
    rasterise_fatal,
    union_sdf,
)

__all__ = ["FATAL", "FREE", "UNKNOWN", "FatalCellCheck", "KnowledgeMap", "RangeSensor",
           "SensorReading", "check_fatal_cells", "check_sensor", "disc_sdf", "fatal_cells_of",
           "polygon_sdf", "rasterise_fatal", "union_sdf"]
