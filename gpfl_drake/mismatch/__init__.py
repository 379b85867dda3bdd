"""GP control when the nominal model is wrong (issue #13): a true robot that differs from its URDF.

:mod:`~gpfl_drake.mismatch.options` holds the true robot's options (:class:`TrueRobot`: payload,
joint friction, link-mass errors, sensor noise; :func:`default_robot`, the study's scenario; no
pydrake); :mod:`~gpfl_drake.mismatch.world` builds it in Drake and gives the nominal and oracle
models; :mod:`~gpfl_drake.mismatch.study` runs the study of ``examples/mismatch.py``. The residual
model (nominal rigid-body model plus a GP) is :mod:`gpfl_drake.residual`. Details: docs/mismatch.md.
"""

from gpfl_drake.mismatch.options import JointFriction, Payload, SensorNoise, TrueRobot, default_robot

__all__ = ["JointFriction", "Payload", "SensorNoise", "TrueRobot", "default_robot"]
