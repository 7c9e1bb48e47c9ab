"""The bench wing: ``mjx-vehicle bench`` — control-step latency of MPPI (ours and pytorch-mppi), the
learned models' rows, the plant's real-time factor and the physics planner's rows, and the speed targets."""
