"""The CALVIN tabletop (Mees et al. 2022) as a Gymnasium env, built from our own procedural assets."""
