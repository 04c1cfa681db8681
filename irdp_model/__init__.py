"""irdp_model: ImplicitRDP (SSL + VRR), its baselines and ablations, training and inference."""
