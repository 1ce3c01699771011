"""The OpenCL compute layer: device selection and program builds, batched matrix products and
the batched Levenberg-Marquardt solver, each with its NumPy float64 reference."""
