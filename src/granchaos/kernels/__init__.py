"""Every Numba-compiled function of granchaos, and nothing else.

Kernels take plain float64/int64/uint8 NumPy arrays and scalars in reduced units, never raise for a
user's mistake (the Python wrappers validate first) and read no mutable globals.
"""
