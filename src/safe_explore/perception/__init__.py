"""Risk perception: the range sensor and the knowledge map (docs/methods.md §1)."""

from safe_explore.perception.knowledge_map import FATAL, FREE, UNKNOWN, KnowledgeMap
from safe_explore.perception.sensor import RangeSensor, SensorReading, fatal_cells_of

__all__ = ["FATAL", "FREE", "UNKNOWN", "KnowledgeMap", "RangeSensor", "SensorReading",
           "fatal_cells_of"]
