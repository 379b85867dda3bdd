"""What every model file of gpfl_drake shares: its format name and version, the input order, the
header, and the error a file that cannot be used raises (the container: :mod:`gpfl_drake.npzfile`).

:class:`~gpfl_drake.gp_model.GPInverseDynamics` (SE and GIP, one GP per joint) and
:class:`~gpfl_drake.lip_model.LIPInverseDynamics` (one LIP GP over all joints) write such files;
:meth:`GPInverseDynamics.load <gpfl_drake.gp_model.GPInverseDynamics.load>` reads both.
"""

from __future__ import annotations

from gpfl_drake import __version__

INPUT_ORDER = ("q", "v", "vdot")
FORMAT = "gpfl_drake.gp_model"
FORMAT_VERSION = 2


class ModelFileError(ValueError):
    """A model file that cannot be used: corrupt, truncated, of a newer format, or for another robot."""


def header(kernel_name: str, kernel_spec: dict, joint_names, joint_types, fingerprint: str, info: dict) -> dict:
    """The JSON header of a model file."""
    return {"format": FORMAT, "format_version": FORMAT_VERSION, "library_version": __version__, "kernel_name": kernel_name,
            "kernel_spec": kernel_spec, "joint_names": list(joint_names), "joint_types": list(joint_types),
            "fingerprint": fingerprint, "input_order": list(INPUT_ORDER), "info": info}
