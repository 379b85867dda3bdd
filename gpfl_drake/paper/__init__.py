"""The paper's study: its reported numbers, the tracking study, the diagnostics that explain its
outcomes, the report (tables, figures, JSON) of the main job, and the wide-data fidelity comparison.

Modules: :mod:`~gpfl_drake.paper.numbers`, :mod:`~gpfl_drake.paper.study`,
:mod:`~gpfl_drake.paper.diagnostics`, :mod:`~gpfl_drake.paper.report`, :mod:`~gpfl_drake.paper.fidelity`.
It stands on :mod:`gpfl_drake.app` (controllers, learning) like the other studies; nothing below
it imports it.
"""
