"""The RehaStim 2 emulator, a real process on a real pseudo-terminal, driven by our link and by
pysciencemode 1.1.5 (an independent host side): handshake, channel-list mode, its watchdog, its
pulse-train log and its faults."""

from __future__ import annotations

import csv
import subprocess
import sys
import textwrap
import time

import pytest

from conftest import cli
from fesloop.nodes.rehastim2_link import DeviceError, Rehastim2Link
from fesloop.nodes.sciencemode2 import ChannelPulse


class EmulatorProcess:
    def __init__(self, log, *args):
        self.log = log
        self.process = subprocess.Popen([sys.executable, "-m", "fesloop.cli", "emulate", "rehastim2", "--log",
                                         str(log), *args], stdout=subprocess.PIPE, text=True)
        self.path = self.process.stdout.readline().strip()

    def rows(self) -> list[dict]:
        with open(self.log, newline="") as handle:
            return list(csv.DictReader(handle))

    def close(self) -> int:
        self.process.terminate()
        return self.process.wait(timeout=10)


@pytest.fixture
def emulator(tmp_path, request):
    started = []

    def start(*args):
        started.append(EmulatorProcess(tmp_path / f"pulses{len(started)}.csv", *args))
        return started[-1]

    yield start
    for process in started:
        if process.process.poll() is None:
            process.close()


def initialised(device: EmulatorProcess, channels: list[int], interval_ms: float = 40.0) -> Rehastim2Link:
    """Our link to the emulator, past the handshake and InitChannelListMode."""
    link = Rehastim2Link(device.path)
    link.open()
    link.init_channels(channels, interval_ms)
    return link


def settle(link: Rehastim2Link, timeout_s: float = 1.0) -> None:
    deadline = time.monotonic() + timeout_s
    while link.busy:
        assert time.monotonic() < deadline, "no answer"
        link.poll()
        time.sleep(0.001)


def test_link_drives_the_emulator_and_it_logs_what_it_delivers(emulator):
    device = emulator()
    assert device.path.startswith("/dev/pts/")
    link = Rehastim2Link(device.path)
    link.open()
    link.init_channels([1, 3], 25.0, low_frequency_factor=1, low_frequency_channels=[3])
    assert link.send_update([ChannelPulse(300, 40), ChannelPulse(10, 15)])   # 10 us: the device gives 20
    assert not link.send_update([ChannelPulse(310, 41), ChannelPulse(0, 0)])     # one in flight: it waits
    assert not link.send_update([ChannelPulse(320, 42), ChannelPulse(0, 0)])     # replaces the waiting one
    sent = []
    while link.busy:   # the first answer sends the waiting update: poll says so, once
        sent.append(link.poll())
        time.sleep(0.001)
    assert sent.count(True) == 1
    link.stop()
    link.close()
    assert device.close() == 0
    rows = [(r["event"], int(r["channel"]), int(r["current_ma"]), int(r["pulse_width_us"]), float(r["interval_ms"]))
            for r in device.rows()]
    assert rows == [("update", 1, 40, 300, 25.0), ("update", 3, 15, 20, 50.0),
                    ("update", 1, 42, 320, 25.0), ("update", 3, 0, 0, 50.0),
                    ("stop", 1, 0, 0, 25.0), ("stop", 3, 0, 0, 50.0)]
    assert link.updates_replaced == 1
    assert len(link.latencies_s) == 4 and all(0 < latency < 0.2 for latency in link.latencies_s)


def test_pysciencemode_drives_the_emulator(emulator):
    pytest.importorskip("pysciencemode")
    device = emulator()
    script = textwrap.dedent(f"""
        import os
        from pysciencemode import Channel, Rehastim2
        stimulator = Rehastim2({device.path!r})
        channels = [Channel(mode="single", no_channel=2, amplitude=35, pulse_width=250, device_type="rehastim2"),
                    Channel(mode="doublet", no_channel=5, amplitude=20, pulse_width=400, device_type="rehastim2")]
        stimulator.init_channel(stimulation_interval=33, list_channels=channels)
        stimulator.start_stimulation(upd_list_channels=channels)
        stimulator.end_stimulation()
        os._exit(0)   # its threads poll the port forever
        """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0, done.stderr
    device.close()
    rows = [(r["event"], r["channel"], r["current_ma"], r["pulse_width_us"], r["interval_ms"]) for r in device.rows()]
    assert rows == [("update", "2", "35", "250", "33"), ("update", "5", "20", "400", "33"),
                    ("stop", "2", "0", "0", "33"), ("stop", "5", "0", "0", "33")]


def test_stop_while_an_update_is_unanswered(emulator):
    device = emulator("--fault", "late@50")
    link = initialised(device, [4])
    link.send_update([ChannelPulse(200, 30)])
    link.stop()          # the update's answer comes first, then Stop's
    link.close()
    device.close()
    assert [r["event"] for r in device.rows()] == ["update", "stop"]


def test_the_device_watchdog_stops_stimulation_without_updates(emulator):
    device = emulator("--watchdog-ms", "200")
    link = initialised(device, [1])
    link.send_update([ChannelPulse(200, 30)])
    settle(link)
    fed_until = time.time()
    for _ in range(8):               # fed: keeps stimulating
        time.sleep(0.05)
        link.keep_alive_s = 0.0
        link.keep_alive()
    time.sleep(0.5)                  # not fed
    rows = device.rows()
    assert [r["event"] for r in rows] == ["update", "watchdog"]
    assert float(rows[1]["time_s"]) - fed_until > 0.4   # the feeding counted
    link.send_update([ChannelPulse(200, 30)])          # after its watchdog the device wants an init
    with pytest.raises(DeviceError, match="wrong mode"):
        settle(link)
    link.close()


@pytest.mark.parametrize("fault, reason", [("error@2", "stimulator error: electrode error"),
                                           ("close@2", "went away"),
                                           ("garble@2", "garbled answer"),
                                           ("late@400", "no answer to StartChannelListMode within 250 ms")])
def test_faults(emulator, fault, reason):
    device = emulator("--fault", fault)
    link = Rehastim2Link(device.path, answer_timeout_s=0.25)
    link.open()
    if fault.startswith("late"):
        link.answer_timeout_s = 1.0
        link.init_channels([2], 50.0)
        link.answer_timeout_s = 0.25
    else:
        link.init_channels([2], 50.0)
        link.send_update([ChannelPulse(100, 10)])
        settle(link)
    link.send_update([ChannelPulse(110, 11)])
    with pytest.raises(DeviceError, match=reason):
        settle(link)
    link.close()


def test_bad_fault_is_exit_2():
    done = cli("emulate", "rehastim2", "--fault", "melt@3")  # argparse refuses it, in this process
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith("fesloop emulate: error: --fault: fault 'melt@3': expected")
