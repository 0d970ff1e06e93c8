"""Plant simulator: one hysteretic LAU per unit (and, later, the rigid platform).

Inputs are setpoints (:class:`lau_platform.signals.ActuatorCommand`), outputs are sensor
readings (:class:`lau_platform.signals.SensorFrame`); the truth is exposed for analysis only.
"""

import lau_platform  # noqa: F401  (first: it places the kernels' numba cache)
