"""The LCM messages of an arm driven by Drake's iiwa driver, in torque-only mode: the channels, the
fields read and written, and what makes a message unusable.

Channels are Drake's defaults (:data:`STATUS_CHANNEL`, :data:`COMMAND_CHANNEL`); the types are
``drake.lcmt_iiwa_status`` and ``drake.lcmt_iiwa_command``.

A controller reads from each status (:func:`read_status`):

==========================  =========================================================
``utime``                   the status time [µs]; the controller's clock (its reference
                            starts at the first status it answers) and the ``utime`` of
                            the command that answers it
``num_joints``              must be the robot's joint count
``joint_position_measured`` ``q`` [rad]
``joint_velocity_estimated`` ``q̇`` [rad/s]
==========================  =========================================================

and no other field: ``joint_position_commanded``, ``joint_position_ipo`` (which drake-iiwa-driver
fills with NaN outside its commanding states), ``joint_torque_measured``,
``joint_torque_commanded`` and ``joint_torque_external`` are left to a log. A status is refused
(:class:`RefusedMessage`, and never answered) when it does not decode, when ``num_joints`` is not
the robot's, when ``q`` or ``q̇`` holds a NaN or an infinity, and when ``utime`` is negative
(drake-iiwa-driver sends ``utime = -1`` until its clock is synchronized with the robot's).

A controller writes each command as ``IiwaCommandSender`` does in ``IiwaControlMode.kTorqueOnly``
(:func:`torque_command`): ``num_joints = 0`` and an empty ``joint_position``, ``num_torques`` = the
joint count, ``joint_torque`` [N·m], and ``utime`` = the answered status's ``utime``, copied as an
integer (``IiwaCommandSender`` writes its time input times 1e6, truncated, which need not give the
same integer back). drake-iiwa-driver uses such a command only in its ``--torque_only`` mode (see
docs/robot.md): its position mode reads ``joint_position``.

Both directions use the messages' fixed byte layout directly (the lcm-gen classes' fingerprint,
big-endian fields in declaration order): a status of the expected size and fingerprint is read
without building a message object, and a command is packed in one call. Anything else (another
size, another fingerprint) goes through the lcm-gen class, whose error names what is wrong.

A simulated arm reads from each command (:func:`read_command`) ``utime``, ``num_torques`` and
``joint_torque``; a command that does not decode, has another torque count or a non-finite torque
is refused.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from drake import lcmt_iiwa_command, lcmt_iiwa_status

#: Drake's channel of ``lcmt_iiwa_status`` (drake-iiwa-driver's ``--lcm_status_channel`` default).
STATUS_CHANNEL = "IIWA_STATUS"
#: Drake's channel of ``lcmt_iiwa_command`` (drake-iiwa-driver's ``--lcm_command_channel`` default).
COMMAND_CHANNEL = "IIWA_COMMAND"

#: Why a message is refused: the keys of :attr:`RefusedMessage.reason`.
REASONS = ("undecodable", "joint_count", "not_finite", "unsynchronized")


class RefusedMessage(ValueError):
    """A message that is not used: ``reason`` is one of :data:`REASONS`, the text says what was wrong."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True)
class Status:
    """The fields of one ``lcmt_iiwa_status`` that a controller reads.

    Attributes
    ----------
    utime : int
        The status time [µs] (≥ 0).
    q, v : ndarray [n]
        ``joint_position_measured`` [rad] and ``joint_velocity_estimated`` [rad/s], finite.
    x : ndarray [2n]
        ``[q, v]`` (``q`` and ``v`` are views of it).
    """

    utime: int
    q: np.ndarray
    v: np.ndarray
    x: np.ndarray = field(repr=False, default=None)

    def __post_init__(self):
        if self.x is None:
            object.__setattr__(self, "x", np.concatenate([self.q, self.v]))


def _decode(kind, data: bytes, what: str):
    try:
        return kind.decode(data)
    except Exception as exc:  # LCM raises ValueError, struct.error or IndexError on bad bytes
        raise RefusedMessage("undecodable", f"{what} does not decode as {kind.__name__} ({type(exc).__name__}: {exc})") from None


def _finite_vector(values, field: str, what: str) -> np.ndarray:
    x = np.array(values, dtype=float)
    if not np.all(np.isfinite(x)):
        bad = int(np.flatnonzero(~np.isfinite(x))[0])
        raise RefusedMessage("not_finite", f"{what}: {field}[{bad}] is {x[bad]} (joint {bad + 1})")
    return x


#: The 8 bytes that open every ``lcmt_iiwa_status`` and ``lcmt_iiwa_command`` (the types' fingerprints).
STATUS_FINGERPRINT = lcmt_iiwa_status._get_packed_fingerprint()
COMMAND_FINGERPRINT = lcmt_iiwa_command._get_packed_fingerprint()
_STATUS_HEAD = struct.Struct(">qi")  # utime, num_joints, after the fingerprint
_COMMAND_HEAD = struct.Struct(">qii")  # utime, num_joints, num_torques of a command without joint_position
_STATUS_ARRAYS = 7  # joint_position_measured, joint_velocity_estimated, and five more arrays of num_joints doubles


def _status_fields(data: bytes, num_joints: int):
    """``(utime, num_joints, [q, v])`` of a status, from its fixed layout when its size and fingerprint
    are those of a status for ``num_joints`` joints, else through the lcm-gen class."""
    if len(data) == 20 + 8 * _STATUS_ARRAYS * num_joints and data[:8] == STATUS_FINGERPRINT:
        utime, count = _STATUS_HEAD.unpack_from(data, 8)
        if count == num_joints:
            return utime, count, np.frombuffer(data, dtype=">f8", count=2 * num_joints, offset=20).astype(float)
    msg = _decode(lcmt_iiwa_status, data, "status")
    if msg.num_joints != num_joints:
        return msg.utime, msg.num_joints, None
    return msg.utime, msg.num_joints, np.array(tuple(msg.joint_position_measured) + tuple(msg.joint_velocity_estimated), dtype=float)


def read_status(data: bytes, num_joints: int) -> Status:
    """The :class:`Status` in the bytes of one ``lcmt_iiwa_status``, or :class:`RefusedMessage`."""
    utime, count, x = _status_fields(data, num_joints)
    if x is None:
        raise RefusedMessage("joint_count", f"status for {count} joints, the robot has {num_joints}")
    if not np.all(np.isfinite(x)):
        what = f"status at utime {utime}"
        _finite_vector(x[:num_joints], "joint_position_measured", what)
        _finite_vector(x[num_joints:], "joint_velocity_estimated", what)
    if utime < 0:
        raise RefusedMessage("unsynchronized", f"status with utime {utime}: the driver's clock is not synchronized yet")
    return Status(int(utime), x[:num_joints], x[num_joints:], x)


@lru_cache(maxsize=None)
def _command_layout(num_torques: int) -> struct.Struct:
    # fingerprint, utime, num_joints (0), joint_position (empty), num_torques, joint_torque
    return struct.Struct(f">8sqii{num_torques}d")


def torque_command(utime: int, tau) -> bytes:
    """The bytes of the torque-only ``lcmt_iiwa_command`` that answers the status of ``utime``
    with the joint torques ``tau`` [N·m] (as ``IiwaCommandSender`` in ``kTorqueOnly`` mode writes it)."""
    tau = np.asarray(tau, dtype=float).ravel()
    return _command_layout(tau.size).pack(COMMAND_FINGERPRINT, int(utime), 0, tau.size, *tau.tolist())


def read_command(data: bytes, num_joints: int) -> tuple[int, np.ndarray]:
    """``(utime, joint_torque)`` of the bytes of one torque-only ``lcmt_iiwa_command``, or
    :class:`RefusedMessage` (``joint_count`` for a command with another number of torques, none
    included)."""
    if len(data) == 24 + 8 * num_joints and data[:8] == COMMAND_FINGERPRINT:  # torque-only: no joint_position
        utime, positions, torques = _COMMAND_HEAD.unpack_from(data, 8)
        if positions == 0 and torques == num_joints:
            return int(utime), _finite_vector(np.frombuffer(data, dtype=">f8", count=num_joints, offset=24), "joint_torque",
                                              f"command at utime {utime}")
    msg = _decode(lcmt_iiwa_command, data, "command")
    if msg.num_torques != num_joints:
        raise RefusedMessage("joint_count", f"command with {msg.num_torques} torques at utime {msg.utime}, the robot has "
                                            f"{num_joints} joints (a torque-only command carries one per joint)")
    return int(msg.utime), _finite_vector(msg.joint_torque, "joint_torque", f"command at utime {msg.utime}")
