"""Stage 1, the scene: the one table of parameters (params), loading and validating a scene
file (loader), and the particles it starts with (particles: lattice blocks, emitters)."""

from .loader import Scene, load_scene, parse_scene, scene_from_dict

__all__ = ["Scene", "load_scene", "parse_scene", "scene_from_dict"]
