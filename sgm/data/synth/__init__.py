"""The procedural synthetic indoor benchmark: scenes, ray-cast rendering, planned motions."""
