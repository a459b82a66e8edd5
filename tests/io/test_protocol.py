"""The wire protocol: round trips, the document's examples, and a fuzzed decoder."""

import math
import re
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from traction.plant.serial import protocol as P

DOC = Path(__file__).resolve().parents[2] / "docs" / "protocol.md"
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
u16, u32 = st.integers(0, 2**16 - 1), st.integers(0, 2**32 - 1)

MESSAGES = st.one_of(
    st.builds(P.HelloRequest, u32),
    st.builds(P.Hello, u32, u16, u16, u16, u16, *([f32] * 10), u16),
    st.builds(P.Start, u32),
    st.builds(
        P.Sensor,
        u32,
        st.integers(0, 2**64 - 1),
        f32,
        f32,
        f32,
        u32,
        st.integers(-(2**63), 2**63 - 1),
        f32,
        f32,
        f32,
        f32,
        f32,
        u32,
    ),
    st.builds(P.CommandMsg, u32, f32, f32, u16),
    st.builds(P.Fault, u16, u32, st.binary(min_size=32, max_size=32)),
    st.builds(P.Stop, u16),
)


def test_crc_is_ccitt_false():
    assert P.crc16(b"123456789") == 0x29B1


@settings(max_examples=300, deadline=None)
@given(MESSAGES)
def test_every_message_type_round_trips(msg):
    frame = P.encode(msg)
    assert frame[:1] == frame[-1:] == b"\x00" and b"\x00" not in frame[1:-1]
    assert P.decode_frame(frame[1:-1]) == msg
    assert list(P.Decoder().feed(frame)) == [msg]


def test_nan_survives_the_wire():
    m = P.Sensor(0, 0, 1.0, math.nan, math.nan, P.NO_FRAME, 0, 0.0, 0.0, math.nan, 0, 0, 0)
    back = P.decode_frame(P.encode(m)[1:-1])
    assert math.isnan(back.ts_mm) and math.isnan(back.Fg_ref_N) and back.cam_frame_id == P.NO_FRAME


def doc_frames():
    text = DOC.read_text()
    return re.findall(r"```frame (\w+)\n([0-9a-f ]+)\n```", text)


def test_the_documents_example_frames_decode_to_what_it_says():
    frames = doc_frames()
    assert {name for name, _ in frames} == {m.__name__ for m in P.MESSAGES.values()}
    for name, hexes in frames:
        raw = bytes.fromhex(hexes)
        assert raw[:1] == raw[-1:] == b"\x00", name  # a delimiter before and after
        msg = P.decode_frame(raw[1:-1])
        assert type(msg).__name__ == name
        assert P.encode(msg) == raw
    decoded = {name: P.decode_frame(bytes.fromhex(h)[1:-1]) for name, h in frames}
    s = decoded["Sensor"]  # the values the document's prose gives
    assert (s.seq, s.time_us, s.Fd_N, s.ts_mm, s.cam_frame_id, s.cam_time_us) == (
        42,
        420000,
        3.25,
        1.0625,
        12,
        366667,
    )
    assert decoded["CommandMsg"] == P.CommandMsg(41, 1.0, -0.5, 100)
    assert decoded["Fault"].message == "watchdog: drivers stopped"
    # the document's field tables have the sizes the code packs
    for cls in P.MESSAGES.values():
        heading = re.search(
            rf"### 0x{cls.TYPE:02x} \w+ \([^)]*\), (\d+) bytes", DOC.read_text(), re.IGNORECASE
        )
        assert heading, cls.__name__
        assert int(heading.group(1)) == struct.calcsize(cls.FORMAT), cls.__name__


@pytest.mark.parametrize(
    "mutate,kind,message",
    [
        (
            lambda pkt: pkt[:-1] + bytes([pkt[-1] ^ 0x01]),
            "crc",
            r"CRC mismatch: got 0x[0-9a-f]{4}, computed 0x[0-9a-f]{4}",
        ),
        (lambda pkt: bytes([2]) + pkt[1:], "version", r"protocol version 2, expected 1"),
        (lambda pkt: pkt[:1] + bytes([0x7F]) + pkt[2:], "type", r"unknown message type 0x7f"),
    ],
)
def test_each_kind_of_bad_frame_is_rejected_counted_and_said(mutate, kind, message):
    from cobs import cobs

    packet = cobs.decode(P.encode(P.Stop(0))[1:-1])
    bad = mutate(packet)
    if kind != "crc":  # keep the CRC right so the check under test is the one that fires
        bad = bad[:-2] + struct.pack("<H", P.crc16(bad[:-2]))
    dec = P.Decoder()
    assert list(dec.feed(cobs.encode(bad) + b"\x00")) == []
    assert dec.errors[kind] == 1
    assert re.fullmatch(message, dec.last_error), dec.last_error  # what a log shows


def test_a_bad_cobs_frame_is_counted_and_said():
    dec = P.Decoder()
    assert list(dec.feed(b"\x00\x05\x01\x00")) == []  # a code byte promising 4 bytes, 1 sent
    assert dec.errors["cobs"] == 1 and dec.last_error.startswith("bad COBS: ")


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=600), st.lists(MESSAGES, max_size=4), st.integers(0, 64))
def test_fuzzed_streams_never_raise_never_yield_a_bad_frame_and_resync(noise, msgs, cut):
    """Random bytes, then valid frames, with the stream cut at random points."""
    dec = P.Decoder()
    stream = noise + b"\x00" + b"".join(P.encode(m) for m in msgs)
    out = []
    for i in range(0, len(stream), max(1, cut)):
        out += list(dec.feed(stream[i : i + max(1, cut)]))  # never raises
    for m in out:  # whatever came out is a well-formed message that re-encodes and re-decodes
        assert P.decode_frame(P.encode(m)[1:-1]) == m
    assert out[-len(msgs) :] == msgs if msgs else True


@settings(max_examples=200, deadline=None)
@given(st.lists(MESSAGES, min_size=1, max_size=5), st.data())
def test_mutated_valid_streams_drop_only_the_damaged_frames(msgs, data):
    frames = [P.encode(m) for m in msgs]
    k = data.draw(st.integers(0, len(frames) - 1))
    f = bytearray(frames[k])
    pos = data.draw(st.integers(0, len(f) - 1))  # delimiters included
    f[pos] ^= data.draw(st.integers(1, 255))
    frames[k] = bytes(f)
    dec = P.Decoder()
    out = list(dec.feed(b"".join(frames) + b"\x00"))  # a lone 0x00 flushes a cut last frame
    others = [m for i, m in enumerate(msgs) if i != k]
    # the flip can only damage its own frame (a flip to 0x00 splits it in two; a flipped
    # delimiter merges it with the next frame's leading one, or the last frame's): every other
    # frame survives, in order; the damaged one is dropped and counted, or (when the flip
    # keeps the CRC right, about 1 in 65536) decodes to a different, well-formed message
    it = iter(out)
    assert all(any(m == o for o in it) for m in others)  # others is a subsequence of out
    extra = len(out) - len(others)
    assert 0 <= extra <= 2
    assert dec.error_count >= 1 or extra >= 1


# -- what mutation testing (benchmarks/mutation.py) found unguarded ------------------------


def test_a_fault_carries_32_bytes_of_utf8_text_padded_with_nuls():
    f = P.Fault.make(4, 17, "é" * 20)  # 40 bytes of UTF-8: cut to 32
    assert (f.code, f.detail, len(f.text)) == (4, 17, 32)
    assert f.text == ("é" * 16).encode("utf-8") and f.message == "é" * 16
    short = P.Fault.make(1, 0, "watchdog")
    assert short.text == b"watchdog" + b"\x00" * 24 and short.message == "watchdog"
    assert list(P.Decoder().feed(P.encode(short))) == [short]


def test_the_decoder_counts_frames_and_errors_and_keeps_the_last_error():
    dec = P.Decoder()
    assert (dec.frames, dec.error_count, dec.last_error) == (0, 0, "")
    good = P.encode(P.Stop(2))
    bad = bytearray(good)
    bad[3] ^= 0xFF  # a CRC or COBS error
    assert list(dec.feed(good + good)) == [P.Stop(2), P.Stop(2)]
    assert dec.frames == 2
    list(dec.feed(bytes(bad) + good))
    assert dec.frames == 3 and dec.error_count == 1 and dec.last_error
    kind = next(k for k, n in dec.errors.items() if n)
    first = dec.last_error
    list(dec.feed(bytes(bad)))
    assert dec.errors[kind] == 2 and dec.last_error == first
    list(dec.feed(b"\x00" + b"\x01" * (P.MAX_FRAME + 1) + b"\x00" + good))
    assert dec.errors["overlong"] == 1 and dec.frames == 4
    assert dec.last_error == f"more than {P.MAX_FRAME} bytes without a delimiter"


def test_a_protocol_error_says_its_kind_and_message():
    e = P.ProtocolError("crc", "CRC mismatch")
    assert (e.kind, str(e)) == ("crc", "CRC mismatch")


@pytest.mark.parametrize(
    "field, value, phrase",
    [
        ("ks_N_per_mm", 0.0, "ks_N_per_mm = 0.0 (must be finite and > 0)"),
        ("gauge_range_N", math.inf, "gauge_range_N = inf (must be finite and > 0)"),
        ("v1_max_mm_s", 1e-30, None),  # tiny but positive: coherent
        ("dl_max_mm", -50.0, "dl_min_mm..dl_max_mm = -50.0..-50.0 (must be finite with min < max)"),
        ("du_min_mm", math.nan, "du_min_mm..du_max_mm = nan..50.0 (must be finite with min < max)"),
        ("camera_rate_hz", 0, "camera_rate_hz = 0 (must be >= 1)"),
        ("camera_rate_hz", 1, None),
        ("watchdog_default_ms", 0, "watchdog_default_ms = 0 (must be >= 1)"),
        ("watchdog_default_ms", 1, None),
    ],
)
def test_a_hello_names_each_incoherent_field_at_its_edge(field, value, phrase):
    from tests.factories import hello

    base = {"dl_min_mm": -50.0, "dl_max_mm": 50.0, "du_min_mm": -50.0, "du_max_mm": 50.0}
    h = hello(**{**base, field: value})
    assert P.hello_problems(h) == ([] if phrase is None else [phrase])


def _packet(body: bytes) -> bytes:
    from cobs import cobs

    return b"\x00" + cobs.encode(body + struct.pack("<H", P.crc16(body))) + b"\x00"


@pytest.mark.parametrize(
    "body, message",
    [
        (bytes([P.VERSION]), "frame of 3 bytes is too short"),
        (bytes([P.VERSION, P.Stop.TYPE]), "Stop body of 0 bytes, expected 2"),  # 4 bytes
        (bytes([P.VERSION, P.Stop.TYPE, 0, 0, 0]), "Stop body of 3 bytes, expected 2"),
    ],
)
def test_a_frame_of_the_wrong_length_is_a_length_error_that_says_its_sizes(body, message):
    dec = P.Decoder()
    assert list(dec.feed(_packet(body))) == []
    assert dec.errors["length"] == 1 and dec.last_error == message


def test_each_overlong_run_counts_once():
    dec = P.Decoder()
    run = b"\x01" * (P.MAX_FRAME + 1)
    list(dec.feed(run + b"\x00" + run + b"\x00" + P.encode(P.Stop(0))))
    assert dec.errors["overlong"] == 2 and dec.frames == 1
