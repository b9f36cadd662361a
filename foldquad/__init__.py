"""The applications on top of the two processes: the ``foldquad`` command (:mod:`foldquad.cli`:
run, sim, campaign, bench, plot, airframe, endurance), the run orchestrator and its ground
station (:mod:`foldquad.run`), the in-process closed loop (:mod:`foldquad.sim`), the
ground-station client and ``foldquad-gcs`` (:mod:`foldquad.gcs`), campaigns on Dask
(:mod:`foldquad.campaign`) and the benchmarks (:mod:`foldquad.bench`). May import anything
(``docs/architecture.md``); nothing below imports it.
"""
