"""Trajectory datasets: generation, HDF5 files, the PyTorch reader."""
