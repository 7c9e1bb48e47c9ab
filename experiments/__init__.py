"""Experiments: configs, the composition of plants and controllers, the CLI and the study protocol."""
