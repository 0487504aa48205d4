"""Conditional point-cloud diffusion: variance schedule, samplers (the ε-network is in model/)."""
