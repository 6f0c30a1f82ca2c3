"""CALVIN's benchmark protocol without PyBullet: task specs and oracles, chains, start states, language, results."""
