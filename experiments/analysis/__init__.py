"""The analysis wing: what a plant's mismatch is (``mismatch`` and its decomposition), how a scenario was
chosen (``scenario-choice``, ``scenario-sweep``) and how the observer was tuned (``tune-observer``)."""
