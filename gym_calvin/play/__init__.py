"""The scripted play agent (scene queries, motion primitives, plans per task family) and play-data generation."""
