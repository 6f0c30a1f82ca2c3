"""The simulator: procedural assets, the Panda, the PyBullet scene, and CALVIN's state vectors."""
