"""Spline kernels: bases, evaluation, Bézier extraction, Hermite conversion, quadrature."""
