"""The application layer the studies share (:mod:`gpfl_drake.paper`, :mod:`gpfl_drake.mismatch`,
:mod:`gpfl_drake.sweep`), above the Drake edge and below the studies:

- :mod:`~gpfl_drake.app.controllers`: the controller registry, names → laws and systems;
- :mod:`~gpfl_drake.app.learning`: the data protocol and training settings, collect → train →
  evaluate, the file cache and its keys;
- :mod:`~gpfl_drake.app.threads`: thread counts of torch, BLAS and numba for a block of work;
- :mod:`~gpfl_drake.app.cli`: what the command lines share (status output through ``logging``).
"""
