"""Rerun logging of recordings and datasets (`irdp-data viz`)."""
