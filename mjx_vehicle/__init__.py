"""mjx-vehicle: the world side of the ICODE-MPPI study.

Everything a controller does not own lives here: state conventions, the nominal bicycle model,
the shared RK4 integrator, reference paths, disturbances, plants, the closed-loop episode runner
and metrics computed from episode logs.
"""

__version__ = "0.1.0"
