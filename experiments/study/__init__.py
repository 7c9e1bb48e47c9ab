"""``mjx-vehicle study``: train every residual, run every controller under every evaluation,
aggregate, draw, render and report — one command, resumable, on one machine or on Ray.

The package's modules are the pipeline's stages, in order:

- :mod:`~experiments.study.vocabulary`: the names both sides share — evaluations, episode names,
  the plan's units (:class:`Training`, :class:`Episode`, :class:`Video`), config edits;
- :mod:`~experiments.study.plan`: ``[study]`` expanded into those units;
- :mod:`~experiments.study.units`: each unit as a pure function of bytes (train, episode, video);
- :mod:`~experiments.study.store`: the study directory, and which units are done;
- :mod:`~experiments.study.scheduler`: runs the units that are not done, each after what it needs;
- :mod:`~experiments.study.executors`: where they run (this process, a process pool, Ray);
- :mod:`~experiments.study.run`: :func:`~experiments.study.run.run_study`, the whole of it;
- :mod:`~experiments.study.report`: tables, findings, figures and ``report.html`` from the directory.

Layout of the study directory::

    config.toml                 the resolved config (a resumed study must match it)
    configs/PLANT.toml          each plant's resolved episode config (its default scenario included)
    models/KEY/                 one trained residual (model.pt, training.json, …); KEY names the
                                plant, path and kind and ends in the hash of the config that made it
    episodes/NAME.npz|json      one EpisodeLog and its metrics (the .json, written last, marks it done)
    episodes/NAME.error.json    a unit that raised: its error (the study goes on; --force retries)
    tables/                     table2 (the paper's layout), full, transfer, training, losses (.md, .csv)
    figures/                    trajectories, error over time, box plots, control-rate densities
    videos/PLANT_PATH.mp4       nominal MPPI beside the first learned controller
    summary.json, report.html   every number, and one page with all of it

The work is a set of *units* (a training, an episode, a video), each a pure function of its
config text and the bytes of the units it needs, returning the bytes of the files it makes; the
driver writes those files atomically. So the same units run in this process, in a process pool or
as Ray tasks on a cluster without a shared file system, and an interrupted study (even by kill -9)
resumes from the units whose files are complete.
"""
