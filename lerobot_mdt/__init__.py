"""Multimodal Diffusion Transformer (Reuss and Lioutikov) as a LeRobot policy plugin."""
