"""The embedded default sequence: a rendered hallway with look-alike doors and distinct posters
(:mod:`slam.sim.hallway`, textures in :mod:`slam.sim.textures`)."""
