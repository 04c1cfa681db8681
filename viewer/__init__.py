"""Rerun logging of recordings and datasets (`irdp-data viz`); see docs/viewer.md.

- `viewer.dataset_view`: one dataset episode (camera, TCP, force, virtual target, compliance, plots);
- `viewer.recording_view`: a raw recording, every topic at its native rate, gaps and repeats marked;
- `viewer.chunk_view`: the training loader's action chunks, back in world coordinates;
- `viewer.blueprint`: the layouts; `viewer.entities`: entity paths and timelines;
- `viewer.session`: file / native viewer / loopback web viewer; `viewer.rrd`: read a saved .rrd back;
- `viewer.png`: the static PNG; `viewer.cli`: the `irdp-data viz` subcommand.
"""
