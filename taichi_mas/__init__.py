"""taichi-mas: mobile actuator networks neutralising a diffusing pollutant.

Importing the package initialises nothing; call :func:`taichi_mas.runtime.init`
(the CLI does) before building a :class:`taichi_mas.simulation.Simulation`.
"""

__version__ = "0.1.0"
