"""Framing against the document: a delimiter before every frame, the over-long rule, and a
decoder whose result does not depend on how the stream is cut into reads."""

import re
from itertools import pairwise
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from traction.plant.serial import protocol as P

from .test_protocol import MESSAGES

DOC = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
EXAMPLES = re.findall(r"```frame (\w+)\n([0-9a-f ]+)\n```", DOC)
NONZERO = st.binary(min_size=1, max_size=40).map(lambda b: b.replace(b"\x00", b"\x5a"))


def doc_max_frame() -> int:
    m = re.search(r"at most \*\*(\d+) bytes between delimiters\*\*", DOC)
    assert m, "the document states the longest frame"
    return int(m.group(1))


@settings(max_examples=100, deadline=None)
@given(NONZERO, st.sampled_from(EXAMPLES))
def test_stray_bytes_before_an_example_frame_cost_only_themselves(stray, example):
    """Line noise before a frame (no delimiter of its own) is one bad frame, counted; the
    document's frame after it still decodes."""
    raw = bytes.fromhex(example[1])
    expected = P.decode_frame(raw.strip(b"\x00"))
    dec = P.Decoder()
    out = list(dec.feed(stray + raw))
    assert [P.encode(m) for m in out] == [P.encode(expected)]
    assert dec.error_count == 1


def _decode(chunks):
    dec = P.Decoder()
    out = []
    for c in chunks:
        out += [P.encode(m) for m in dec.feed(c)]  # bytes: NaN-safe comparison
    return out, dict(dec.errors), dec.frames


def _damaged(frame: bytes, pos: int, flip: int) -> bytes:
    f = bytearray(frame)
    f[pos % len(f)] ^= flip
    return bytes(f)


PART = st.one_of(
    MESSAGES.map(P.encode),
    st.tuples(MESSAGES.map(P.encode), st.integers(0, 200), st.integers(1, 255)).map(
        lambda a: _damaged(*a)
    ),
    st.binary(max_size=120),  # noise with zeros in it
    st.binary(min_size=200, max_size=700).map(lambda b: b.replace(b"\x00", b"\x01")),  # long
    st.just(b"\x00"),
)


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(PART, max_size=8).map(b"".join), st.lists(st.integers(0, 4000), max_size=12))
def test_the_decoded_frames_and_errors_do_not_depend_on_the_chunking(stream, cuts):
    whole = _decode([stream])
    bytewise = _decode([stream[i : i + 1] for i in range(len(stream))])
    edges = sorted({0, len(stream), *(c % (len(stream) + 1) for c in cuts)})
    chunked = _decode([stream[a:b] for a, b in pairwise(edges)])
    assert bytewise == whole
    assert chunked == whole


def test_the_over_long_rule_is_the_documents():
    """At most the document's number of bytes between delimiters; one byte more is one
    ``overlong`` error, and the rest of that run up to the next 0x00 is no frame of its own."""
    limit = doc_max_frame()
    assert limit == P.MAX_FRAME
    good = P.encode(P.Stop(0))
    for n, overlong in ((limit, 0), (limit + 1, 1), (limit + 300, 1), (3 * limit, 1)):
        stream = b"\x07" * n + good
        for chunks in ([stream], [stream[i : i + 1] for i in range(len(stream))]):
            dec = P.Decoder()
            out = [m for c in chunks for m in dec.feed(c)]
            assert out == [P.Stop(0)], n
            assert dec.errors["overlong"] == overlong, n
            assert dec.error_count == 1, (n, dec.errors)  # the run is one bad frame, not two
    # the longest message (HELLO) fits with room to spare
    assert len(P.encode(P.Hello(*([0] * 5), *([1.0] * 10), 1))) - 2 < limit
