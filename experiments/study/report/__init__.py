"""A study's outputs, all computed from its directory (:func:`~experiments.study.report.write.write_outputs`):

- :mod:`~experiments.study.report.aggregate`: mean ± std over seeds (training seeds) per plant,
  path, controller and evaluation, lost runs apart; each learned controller's ratios of means;
- :mod:`~experiments.study.report.comparisons`: ``summary.json``'s paired comparisons, from the
  episodes' records;
- :mod:`~experiments.study.report.tables`: Table II in the paper's layout, the full, transfer and
  training tables (Markdown and CSV);
- :mod:`~experiments.study.report.map`: the map of where learning pays, every method with its ratios;
- :mod:`~experiments.study.report.findings`: "where ICODE-MPPI loses", computed from the numbers;
- :mod:`~experiments.study.report.figures`: the paper's figures (trajectories, box plots, densities);
- :mod:`~experiments.study.report.html`: ``report.html``, one self-contained page.
"""
