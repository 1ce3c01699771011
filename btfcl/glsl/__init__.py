"""The host side of the GLSL runtime (``runtime_glsl/``): shader sources for fitted models,
a moderngl host, trimmed scene libraries and per-fragment shader costs."""
