"""The ScienceMode 2 codec: our frames equal pysciencemode 1.1.5's for the same commands, and the
decoder reads pysciencemode's frames back and only ever returns packets or raises FramingError."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fesloop.nodes import sciencemode2 as sm2
from fesloop.nodes.sciencemode2 import ChannelPulse, Command, Decoder, FramingError

pysciencemode = pytest.importorskip("pysciencemode")
from pysciencemode.rehastim2_interface import Rehastim2  # noqa: E402
from pysciencemode.utils import calc_electrode_number, packet_construction  # noqa: E402
from crccheck.crc import Crc8  # noqa: E402

NUMBERS = [n for n in range(256) if n not in sm2.STUFFED]


def reference(number: int, **attributes) -> Rehastim2:
    """A Rehastim2 made without opening a port: only the attributes its packet builders read."""
    device = object.__new__(Rehastim2)
    device.packet_count = number
    device.inter_pulse_interval = 2
    device.low_frequency_factor = 0
    for name, value in attributes.items():
        setattr(device, name, value)
    return device


@given(st.binary(max_size=300))
def test_crc8_is_crccheck_crc8(data):
    assert sm2.crc8(data) == Crc8.calc(data)


@pytest.mark.parametrize("number", NUMBERS)
def test_header_only_commands_equal_pysciencemode(number):
    assert sm2.watchdog(number) == packet_construction(number, "Watchdog")
    assert sm2.stop_channel_list(number) == packet_construction(number, "StopChannelListMode")
    assert sm2.init_ack(number) == packet_construction(number, "InitAck", [0])


@settings(max_examples=300)
@given(number=st.sampled_from(NUMBERS),
       channels=st.lists(st.integers(1, 8), min_size=1, max_size=8, unique=True).map(sorted),
       code=st.integers(14, 2048), factor=st.integers(0, 7), data=st.data())
def test_init_channel_list_equals_pysciencemode(number, channels, code, factor, data):
    interval = sm2.interval_ms(code)
    low = data.draw(st.lists(st.sampled_from(channels), unique=True))
    listed = [pysciencemode.Channel(mode="single", no_channel=c, enable_low_frequency=c in low,
                                    device_type="rehastim2") for c in channels]
    device = reference(number, stimulation_interval=interval, low_frequency_factor=factor,
                       electrode_number=calc_electrode_number(listed),
                       electrode_number_low_frequency=calc_electrode_number(listed, enable_low_frequency=True))
    ours = sm2.init_channel_list(number, channels, interval, low_frequency_factor=factor, low_frequency_channels=low)
    assert ours == device._packet_init_stimulation()


@settings(max_examples=300)
@given(number=st.sampled_from(NUMBERS),
       pulses=st.lists(st.tuples(st.integers(0, 500), st.integers(0, 130), st.integers(0, 2)), min_size=1, max_size=8))
def test_start_channel_list_equals_pysciencemode(number, pulses):
    device = reference(number, pulse_width=[p[0] for p in pulses], amplitude=[p[1] for p in pulses],
                       mode=[p[2] for p in pulses])
    ours = sm2.start_channel_list(number, [ChannelPulse(pw, ma, mode) for pw, ma, mode in pulses])
    assert ours == device._packet_start_stimulation()
    # the decoder reads pysciencemode's frame back: what the device would be told
    (packet,) = Decoder().feed(device._packet_start_stimulation())
    assert packet.number == number and packet.command is Command.StartChannelListMode
    told = [(packet.data[i + 1] << 8 | packet.data[i + 2], packet.data[i + 3], packet.data[i])
            for i in range(0, len(packet.data), 4)]
    assert told == list(pulses)


def test_stuffed_data_bytes_round_trip():
    # 0xF0 us pulse width, 15 mA, 85 mA, 10 mA: every data byte of the stuffed set
    frame = sm2.start_channel_list(3, [ChannelPulse(240, 15), ChannelPulse(129, 85), ChannelPulse(10, 10)])
    assert frame.count(sm2.START) == 1 and frame.count(sm2.STOP) == 1
    (packet,) = Decoder().feed(frame)
    assert packet.data == bytes([0, 0, 240, 15, 0, 0, 129, 85, 0, 0, 10, 10])


def test_decoder_splits_and_joins_chunks():
    frames = sm2.watchdog(1) + sm2.stop_channel_list(2) + sm2.start_channel_list(3, [ChannelPulse(300, 40)])
    decoder = Decoder()
    packets = [p for byte in frames for p in decoder.feed(bytes([byte]))]
    assert [(p.number, p.command) for p in packets] == [(1, Command.Watchdog), (2, Command.StopChannelListMode),
                                                        (3, Command.StartChannelListMode)]


@pytest.mark.parametrize("corrupt, reason", [
    (lambda f: f[:2] + bytes([f[2] ^ 0x01]) + f[3:], "checksum"),
    (lambda f: f[:4] + bytes([f[4] ^ 0x03]) + f[5:], "length"),
    (lambda f: f[:1] + b"\x00" + f[2:], "stuffing"),
    (lambda f: f[:-3] + b"\x81\x00" + f[-1:], "checksum"),
    (lambda f: f[:-1] + b"\x00", "stop byte"),
])
def test_decoder_rejects_bad_frames_and_resynchronises(corrupt, reason):
    good = sm2.watchdog(7)
    bad = corrupt(sm2.start_channel_list(5, [ChannelPulse(200, 30)]))
    decoder = Decoder()
    with pytest.raises(FramingError, match=reason):
        decoder.feed(bad + good)
    assert decoder.feed(b"") == [sm2.Packet(7, Command.Watchdog)]


def test_bad_escape_is_a_framing_error():
    payload = bytes([1, Command.StartChannelListMode, 0x81, 0x01])  # 0x01 ^ 0x55 needs no stuffing
    frame = bytes([0xF0, 0x81, sm2.crc8(payload) ^ 0x55, 0x81, len(payload) ^ 0x55]) + payload + b"\x0f"
    with pytest.raises(FramingError, match="stuffing byte"):
        Decoder().feed(frame)


def test_refuses_what_it_cannot_frame():
    with pytest.raises(ValueError, match="packet number"):
        sm2.watchdog(0x0F)
    with pytest.raises(ValueError, match="command 10"):
        sm2.get_stimulation_mode(1)
    with pytest.raises(ValueError, match="0..130"):
        sm2.start_channel_list(1, [ChannelPulse(100, 131)])
    with pytest.raises(ValueError, match="whole number of us"):
        sm2.start_channel_list(1, [ChannelPulse(100.5, 20)])
    with pytest.raises(ValueError, match="8..1025"):
        sm2.init_channel_list(1, [1], 7.5)
    with pytest.raises(ValueError, match="1..8"):
        sm2.init_channel_list(1, [9], 40)


@settings(max_examples=500)
@given(st.lists(st.one_of(st.binary(max_size=40),
                          st.builds(lambda n: sm2.watchdog(n), st.sampled_from(NUMBERS)),
                          st.sampled_from([b"\xf0", b"\x0f", b"\x81", b"\xf0\x81"])), max_size=20))
def test_hostile_bytes_give_packets_or_framing_errors(chunks):
    decoder = Decoder()
    for chunk in chunks + [b""]:
        try:
            packets = decoder.feed(chunk)
        except FramingError:
            continue
        assert all(isinstance(p, sm2.Packet) and 0 <= p.number <= 255 for p in packets)
