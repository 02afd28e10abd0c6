"""Per-call cost of the codec: ``python -m firmware_protocol.bench``.

Compares the fast path (:func:`firmware_protocol.encode` / :func:`decode`) with plain cantools
``Message.encode`` / ``Message.decode`` on the same DBC (best of 5 runs)."""

import timeit

from . import codec
from .messages import Command, Fault, Feedback, PitchState, Sync, WheelFeedback

SAMPLES = (Command(3, 1.2345, (10.5, -59.99), True, True, 255), Sync(65535),
           Feedback(5, -1.5, 2.0, PitchState.LIFTING, Fault.RANGE, 7),
           WheelFeedback(1, (6.0, 0.5), (12.0, -3.0)))


def _us(fn, n=2000):
    return min(timeit.repeat(fn, number=n, repeat=5)) / n * 1e6


def main() -> None:
    print(f"{'message':14s} {'encode fast':>12s} {'cantools':>9s} {'decode fast':>12s} {'cantools':>9s}  (us/call)")
    for msg in SAMPLES:
        arb, data = codec.encode(msg)
        lay, named = codec.signal_values(msg)
        m = codec.database().get_message_by_frame_id(arb)
        print(f"{type(msg).__name__:14s} {_us(lambda: codec.encode(msg)):12.2f} "
              f"{_us(lambda: m.encode(named, strict=True)):9.2f} "
              f"{_us(lambda: codec.decode(arb, data)):12.2f} "
              f"{_us(lambda: m.decode(data, decode_choices=False)):9.2f}")


if __name__ == "__main__":  # pragma: no cover
    main()
