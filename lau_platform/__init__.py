"""lau_platform: control, allocation, simulation and runtime for LAU nanopositioning stages.

The model, parameters and controller design follow the master's thesis "Control of an
Over-Actuated Nanopositioning System by means of Control Allocation" (R. A. Seminario
Reategui, TU Ilmenau); equation numbers in docstrings refer to it.
"""

__version__ = "0.1.0"
