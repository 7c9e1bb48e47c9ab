"""An example mjx-vehicle plugin: one module per registry (paths, plant, controller, residual)."""
