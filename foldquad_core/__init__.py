"""What both processes share and nothing else: config loading and validation, the frozen
airframe parameters, geometry and allocation, attitude and geodesy helpers, typed messages,
scenario data and the HIL link (:mod:`foldquad_core.hil`). Imports neither process nor any
application (checked by import-linter, see ``docs/architecture.md``).
"""
