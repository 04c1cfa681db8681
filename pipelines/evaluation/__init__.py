"""Closed-loop evaluation by role: config, observation adapter, latency, served runner, trial loop,
report, plots and the Rerun recording; `pipelines.evaluate` is the irdp-eval entry point."""
