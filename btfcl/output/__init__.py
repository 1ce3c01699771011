"""The fitted-model output format: texture layouts within OpenGL's limits, their EXR layers,
and the output folder with its ``manifest.json``."""
