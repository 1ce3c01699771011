"""Synthetic BTFs: procedural materials (``materials``) rendered on OpenCL (``render``), with a
NumPy float64 reference of the renderer (``reference``)."""
