"""The nodes' slot and Tick decoders read from the frame's words (firmware_protocol.word_decode) against the general
ones (the frame's one integer, layout.gen_codec): the same values, and the same range errors when checked, for every
node's slot over random frames of both set-point frames."""
import pytest
from hypothesis import given, settings, strategies as st

from firmware_protocol import codec_fd
from firmware_protocol.messages import ProtocolError


def outcome(dec, data, check):
    try:
        return "ok", dec(data, check)
    except ProtocolError as e:
        return "error", str(e)


@settings(max_examples=150, deadline=None)
@given(st.integers(1, codec_fd.MAX_NODES), st.booleans(), st.data())
def test_a_slot_decoded_from_words_is_the_frames_integers(node, check, data):
    fid, n, fast = codec_fd.slot_decoder(node)
    _, _, general = codec_fd.slot_decoder(node, words=False)
    assert fast is not general and fast.__code__.co_names != general.__code__.co_names  # the words, the integer
    frame = data.draw(st.binary(min_size=n, max_size=n))
    a, b = outcome(fast, frame, check), outcome(general, frame, check)
    assert a == b
    if a[0] == "ok":
        assert [type(x) for x in a[1]] == [type(x) for x in b[1]]  # ints stay ints, floats floats
        assert [repr(x) for x in a[1]] == [repr(x) for x in b[1]]  # -0.0 and NaN payloads alike


@settings(max_examples=60, deadline=None)
@given(st.booleans(), st.data())
def test_the_tick_decoded_from_words_is_the_frames_integer(check, data):
    n, fast = codec_fd.tick_decoder()
    _, general = codec_fd.tick_decoder(words=False)
    frame = data.draw(st.binary(min_size=n, max_size=n))
    assert outcome(fast, frame, check) == outcome(general, frame, check)


def test_a_checked_slot_out_of_range_raises_the_same_error():
    fid, n, fast = codec_fd.slot_decoder(1)
    _, _, general = codec_fd.slot_decoder(1, words=False)
    frame = bytearray(n)
    frame[2:4] = (0x7FFF).to_bytes(2, "little")  # node 1's yaw rate at its raw maximum: outside its DBC range
    with pytest.raises(ProtocolError) as e1:
        general(bytes(frame), True)
    with pytest.raises(ProtocolError) as e2:
        fast(bytes(frame), True)
    assert str(e1.value) == str(e2.value)
