"""The Self-SRPE network: point operations, transformer stages, diffusion decoder, pose heads."""
