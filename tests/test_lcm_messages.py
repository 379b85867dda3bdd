"""The LCM message contract: what the controller reads from a status and writes in a command, checked
against Drake's own translators (IiwaStatusReceiver, IiwaCommandSender), and what is refused."""

import numpy as np
import pytest
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm
from pydrake.manipulation import IiwaCommandSender, IiwaControlMode, IiwaStatusReceiver
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, TriggerType
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem

from gpfl_drake.lcm.messages import COMMAND_CHANNEL, STATUS_CHANNEL, RefusedMessage, read_command, read_status, torque_command

N = 7
FIELDS = ("joint_position_measured", "joint_velocity_estimated", "joint_position_commanded", "joint_position_ipo",
          "joint_torque_measured", "joint_torque_commanded", "joint_torque_external")


def status(utime=1000, n=N, seed=0, **fields):
    rng = np.random.default_rng(seed)
    msg = lcmt_iiwa_status()
    msg.utime, msg.num_joints = utime, n
    for name in FIELDS:
        setattr(msg, name, list(fields.get(name, rng.normal(size=n))))
    return msg.encode()


def test_read_status_reads_what_drakes_status_receiver_reads():
    lcm = DrakeLcm("memq://status_receiver")
    builder = DiagramBuilder()
    builder.AddSystem(LcmInterfaceSystem(lcm))
    sub = builder.AddSystem(LcmSubscriberSystem.Make(STATUS_CHANNEL, lcmt_iiwa_status, lcm, use_cpp_serializer=True))
    receiver = builder.AddSystem(IiwaStatusReceiver(N))
    builder.Connect(sub.get_output_port(), receiver.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.Initialize()
    data = status(utime=123456, seed=3)
    lcm.Publish(STATUS_CHANNEL, data)
    simulator.AdvanceTo(1e-3)
    context = receiver.GetMyContextFromRoot(simulator.get_context())
    read = read_status(data, N)
    assert read.utime == 123456
    np.testing.assert_array_equal(read.q, receiver.GetOutputPort("position_measured").Eval(context))
    np.testing.assert_array_equal(read.v, receiver.GetOutputPort("velocity_estimated").Eval(context))


def _sender_command(utime: int, tau) -> lcmt_iiwa_command:
    """What Drake's IiwaCommandSender in kTorqueOnly mode publishes for ``tau`` at time utime·1e-6."""
    lcm = DrakeLcm("memq://command_sender")
    builder = DiagramBuilder()
    sender = builder.AddSystem(IiwaCommandSender(N, IiwaControlMode.kTorqueOnly))
    pub = builder.AddSystem(LcmPublisherSystem.Make(COMMAND_CHANNEL, lcmt_iiwa_command, lcm, use_cpp_serializer=True,
                                                    publish_triggers={TriggerType.kForced}))
    builder.Connect(sender.get_output_port(), pub.get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    sender.get_torque_input_port().FixValue(sender.GetMyContextFromRoot(context), tau)
    sender.get_time_input_port().FixValue(sender.GetMyContextFromRoot(context), [utime * 1e-6])
    got = []
    lcm.Subscribe(COMMAND_CHANNEL, lambda data: got.append(lcmt_iiwa_command.decode(data)))
    diagram.ForcedPublish(context)
    lcm.HandleSubscriptions(0)
    return got[0]


def test_torque_command_is_what_drakes_command_sender_writes_with_the_status_utime_exactly():
    tau = np.linspace(-3.0, 3.0, N)
    utime = 199_996  # the sender's time · 1e6, truncated, gives 199995 here
    ours = lcmt_iiwa_command.decode(torque_command(utime, tau))
    drakes = _sender_command(utime, tau)
    for field in ("num_joints", "joint_position", "num_torques", "joint_torque"):
        assert getattr(ours, field) == getattr(drakes, field), field
    assert ours.num_joints == 0 and ours.num_torques == N
    assert ours.utime == utime and drakes.utime == utime - 1
    assert read_command(torque_command(utime, tau), N) == (utime, pytest.approx(tau))


@pytest.mark.parametrize("make,reason", [
    (lambda: status(n=6), "joint_count"),
    (lambda: status(joint_position_measured=[0.1, np.nan, 0, 0, 0, 0, 0]), "not_finite"),
    (lambda: status(joint_velocity_estimated=[0, 0, 0, np.inf, 0, 0, 0]), "not_finite"),
    (lambda: status(utime=-1), "unsynchronized"),
    (lambda: b"\x00\x01garbage", "undecodable"),
    (lambda: status()[:40], "undecodable"),
])
def test_unusable_statuses_are_refused_with_their_reason(make, reason):
    with pytest.raises(RefusedMessage) as info:
        read_status(make(), N)
    assert info.value.reason == reason


def test_fields_the_controller_does_not_read_may_hold_nan():
    """drake-iiwa-driver fills joint_position_ipo with NaN outside its commanding states."""
    read = read_status(status(joint_position_ipo=[np.nan] * N, joint_torque_external=[np.inf] * N), N)
    assert np.all(np.isfinite(read.q)) and np.all(np.isfinite(read.v))


@pytest.mark.parametrize("data,reason", [
    (torque_command(5, np.zeros(6)), "joint_count"),
    (torque_command(5, []), "joint_count"),
    (torque_command(5, [0, 0, np.nan, 0, 0, 0, 0]), "not_finite"),
    (b"not a command", "undecodable"),
])
def test_unusable_commands_are_refused_with_their_reason(data, reason):
    with pytest.raises(RefusedMessage) as info:
        read_command(data, N)
    assert info.value.reason == reason


@pytest.mark.parametrize("seed", range(5))
def test_the_fixed_layout_reads_what_the_lcm_gen_class_decodes(seed):
    """Statuses and commands are read from their byte layout; lcm-gen's classes are the reference."""
    rng = np.random.default_rng(seed)
    data = status(utime=int(rng.integers(0, 2**62)), seed=seed)
    msg = lcmt_iiwa_status.decode(data)
    read = read_status(data, N)
    assert read.utime == msg.utime
    np.testing.assert_array_equal(read.q, msg.joint_position_measured)
    np.testing.assert_array_equal(read.v, msg.joint_velocity_estimated)
    assert read.q.dtype == np.float64 and read.q.dtype.isnative
    tau = rng.normal(scale=100.0, size=N)
    command = lcmt_iiwa_command()
    command.utime, command.num_joints, command.joint_position, command.num_torques, command.joint_torque = \
        read.utime, 0, [], N, list(tau)
    assert torque_command(read.utime, tau) == command.encode()
    utime, torque = read_command(command.encode(), N)
    assert utime == read.utime
    np.testing.assert_array_equal(torque, tau)


def test_messages_off_the_fixed_layout_are_read_by_the_lcm_gen_class():
    """A status with bytes after it, and a command that carries positions too (drake-iiwa-driver's
    position mode), are not of the torque-only layout but are still what their fields say."""
    data = status(utime=77, seed=9)
    msg = lcmt_iiwa_status.decode(data)
    read = read_status(data + b"\x00" * 8, N)
    assert read.utime == 77
    np.testing.assert_array_equal(read.q, msg.joint_position_measured)
    command = lcmt_iiwa_command()
    command.utime, command.num_joints, command.joint_position = 5, N, list(np.ones(N))
    command.num_torques, command.joint_torque = N, list(np.arange(N, dtype=float))
    utime, torque = read_command(command.encode(), N)
    assert utime == 5
    np.testing.assert_array_equal(torque, np.arange(N))
