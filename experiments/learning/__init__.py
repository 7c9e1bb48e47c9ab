"""The learning wing: the data collection that drives a plant (D_rand, the D_task rounds, the held-out
and acceptance laps), ``mjx-vehicle train`` (collection → fit → rounds), and the learner sweep."""
