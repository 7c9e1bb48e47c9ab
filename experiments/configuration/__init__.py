"""The configuration wing: the typed config (defaults ← preset ← files ← ``--set`` ← flags), the
``[study]`` section and the torch device check."""
