"""NetFTSensor against a local RDT responder: the wrench in N and N m, the sequence
counters, lost records counted, a bad status and a lost responder raised by name."""

import numpy as np
import pytest
from conftest import wait_until
from netft_responder import NetFTResponder

from hvfc_viewer.rig.device import DeviceError, DeviceLostError, ForceTorqueSensor
from hvfc_viewer.rig.netft import RDT_PORT, NetFTSensor, parse_netft_url


def test_the_url_gives_host_and_port():
    assert parse_netft_url("netft://192.168.1.1") == ("192.168.1.1", RDT_PORT)
    assert parse_netft_url("netft://sensor.local:5000") == ("sensor.local", 5000)
    for bad in ("udp://192.168.1.1", "netft://", "192.168.1.1", "netft://h:99999"):
        with pytest.raises(ValueError, match="netft://HOST|port"):
            parse_netft_url(bad)


def test_the_streamed_wrench_in_newtons_and_the_sequence():
    with NetFTResponder() as responder:
        with NetFTSensor(responder.url, counts_per_force=1e6,
                         counts_per_torque=1e4) as sensor:
            assert isinstance(sensor, ForceTorqueSensor)
            wrench = sensor.read()
            assert np.allclose(wrench, [1.0, -2.0, 3.5, 1.0, -2.0, 3.0])
            first = sensor.sequence
            wait_until(lambda: responder.sent >= first + 20, what="20 more records")
            sensor.read()
            assert sensor.sequence >= first + 20 and sensor.ft_sequence == 3 * sensor.sequence
            assert sensor.dropped == 0
            assert responder.requests[0] == (0x1234, 0x0002, 0)  # start streaming, no end
        # close() stops the stream (a datagram: the responder's thread takes it in soon)
        wait_until(lambda: responder.requests[-1] == (0x1234, 0x0000, 0),
                   what="the request that stops the stream")


def test_missing_records_are_counted_and_a_bad_status_raised():
    with NetFTResponder(skip=frozenset({3, 4, 5})) as responder, \
            NetFTSensor(responder.url) as sensor:
        wait_until(lambda: responder.sent >= 10, what="10 records")
        sensor.read()
        assert sensor.dropped == 3
    with NetFTResponder(status=0x80010000) as responder, NetFTSensor(responder.url) as sensor:
        with pytest.raises(DeviceError, match="status 0x80010000"):
            sensor.read()


def test_a_lost_responder_raises_after_the_timeout():
    responder = NetFTResponder()
    with NetFTSensor(responder.url, timeout=0.2) as sensor:
        sensor.read()
        responder.stop()
        with pytest.raises(DeviceLostError, match=r"no record .* for 0.2 s|refuses") as lost:
            wait_until(lambda: sensor.read() is None, timeout=5, what="the loss")
        assert lost.value.name == "netft_lost"


def test_bad_calibration_is_refused():
    with pytest.raises(ValueError, match="counts_per_force"):
        NetFTSensor("netft://127.0.0.1", counts_per_force=0)
