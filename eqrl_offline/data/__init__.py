"""LeRobot-format IO (read v3.0 and v2.1, write through LeRobotDataset) and the analysis store."""

from eqrl_offline.data.store import ChunkWindows, Store, ingest, open_store

__all__ = ["ChunkWindows", "Store", "ingest", "open_store"]
