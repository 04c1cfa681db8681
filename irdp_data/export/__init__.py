"""Exports of an irdp dataset to other codebases' formats, and the import from LeRobot v3.0.

- `dp`: diffusion_policy's ReplayBuffer layout in Zarr format 2 (what zarr 2.x readers open).
- `lerobot`: a LeRobotDataset v3.0 directory (parquet + mp4), written with pyarrow and PyAV.
- `lerobot_import`: a LeRobot v3.0 directory with a wrench and a TCP pose -> an irdp dataset.

Pure numpy / zarr / pyarrow / av: no torch (docs/export.md has the key mapping).
"""

from irdp_data.export.common import ACTION_NAMES, next_pose_action

__all__ = ["ACTION_NAMES", "next_pose_action"]
