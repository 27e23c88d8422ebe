"""taichi_mps: a GPU-accelerated MPS (Moving Particle Semi-implicit) solver for violent free-surface flows.

The method follows Chen & Wan, "The simulation of three-dimensional flow by using GPU-based MPS method" (MPSGPU-SJTU):
see docs/method.md.  Entry points call ``taichi_mps.arch.init_taichi``; importing this package does not start Taichi.
"""
__version__ = "0.1.0"
