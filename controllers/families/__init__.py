"""The built-in controllers, one module per family; each registers its controllers into
:data:`controllers.registry.CONTROLLERS` when imported, and the registry imports every module of
this package the first time it is asked for a name (no import list to keep up to date).

- :mod:`~controllers.families.nominal`: ``mppi`` (the baseline) and ``oracle-mppi`` (knows δ(t)).
- :mod:`~controllers.families.observer`: ``dob-mppi`` (a disturbance observer).
- :mod:`~controllers.families.learned`: ``KIND-mppi`` and ``KIND-dob-mppi`` for every residual kind.
- :mod:`~controllers.families.physics`: ``mujoco-mppi`` (rollouts through the plant's own physics).
"""
