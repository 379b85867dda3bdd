"""The paper's study: its reported numbers, the learning experiment, the tracking study, the
diagnostics that explain its outcomes, and the report (tables, figures, JSON) of the main job.

Modules: :mod:`~gpfl_drake.paper.numbers`, :mod:`~gpfl_drake.paper.learning`,
:mod:`~gpfl_drake.paper.study`, :mod:`~gpfl_drake.paper.diagnostics`, :mod:`~gpfl_drake.paper.report`.
The rest of the library knows nothing of this wing.
"""
