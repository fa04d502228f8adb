"""The benchmark scripts behind `taichi-mas bench`; installed as ``taichi_mas.benchmarks``.

Each also runs alone from a checkout: ``python benchmarks/<name>.py --help``.
"""
