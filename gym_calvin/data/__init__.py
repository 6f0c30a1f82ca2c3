"""Play datasets: the LeRobotDataset schema and writer, conversion of the real CALVIN data, synthetic data."""
