"""The simulated optical world: scene settings, textures, refractive optics, the ray-traced
light-field renderer, the lenslet (plenoptic 1.0) forward model of the Illum, white images, and
exact RLFF ground truth. :class:`sim.world.simworld.SimWorld` is the entry point."""
