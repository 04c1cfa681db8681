"""`irdp-data filter / merge / remove / recompute`: one module per subcommand over irdp_data.dataset_ops."""
