"""irdp_data: recordings (MCAP, ROS 2 bags, ROS 1 bags) to synchronized Zarr datasets."""

__all__ = ["__version__"]
__version__ = "0.1.0"
