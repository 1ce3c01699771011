"""The data core: BTFs and their direction sets, interpolation between directions, colour,
precision, error measures, atomic writes and previews. It uses neither OpenCL nor GLSL."""
