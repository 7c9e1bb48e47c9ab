"""MJCF models, installed with the package as ``mjx_vehicle.models`` (package data): ``xml/car.xml``
is the default ``mujoco-car``; ``xml/README.md`` documents the naming contract."""
