"""Commands from the network's threads to the loop: validated on arrival, applied by the loop's next tick.

    inbox = CommandInbox(limits, counters, answer_now)
    res = inbox.submit(verb, payload)       # bytes (answered at once: a refusal, status, config)
                                            # or a Pending (queued; an e-stop jumps the queue)
    reply = inbox.reply(res, wait, timeout) # the outcome when `wait` (the loop runs in another thread),
                                            # else 'accepted, applied at the next tick'
    for item in inbox.drain(): ...          # the loop thread: each queued (verb, args, future) in order

A malformed or type-confused payload is refused here with the one-line reason of `payloads.parse_command`
and never reaches the loop; nothing raised inside validation escapes. The queue holds validated arguments
only, so what the loop applies is a pure decision of the state machine (amrd.runtime.machine).
"""
from __future__ import annotations

import collections
from concurrent.futures import Future
from typing import Callable, Iterator, NamedTuple

from amrd import payloads as pl

ANSWERED_NOW = ("status", "config")  # read-only verbs answered in the caller's thread


class Pending(NamedTuple):
    """A queued command: the future the loop completes, and the reply if nobody waits for it (a pair: the
    NetPort's `on_command` contract is bytes or (future, accepted reply))."""
    future: Future
    accepted: bytes


class CommandInbox:
    def __init__(self, limits: pl.CommandLimits, counters: collections.Counter,
                 answer_now: Callable[[str], dict]):
        self.limits = limits
        self.counters = counters
        self._answer_now = answer_now  # verb in ANSWERED_NOW -> its document
        self._q: collections.deque = collections.deque()

    def submit(self, verb: str, payload: bytes) -> bytes | Pending:
        """Validate; answer at once (bytes) or enqueue (Pending)."""
        try:
            args = pl.parse_command(verb, payload, self.limits)
        except pl.PayloadError as e:
            self.counters["commands_rejected"] += 1
            return pl.reply_err(str(e))
        except Exception as e:  # never escape
            self.counters["commands_rejected"] += 1
            return pl.reply_err(f"invalid request: {type(e).__name__}: {e}")
        if verb in ANSWERED_NOW:
            return pl.reply_ok(self._answer_now(verb))
        fut: Future = Future()
        item = (verb, args, fut)
        if verb == "estop":
            self._q.appendleft(item)  # jumps the queue
        else:
            self._q.append(item)
        self.counters["commands_queued"] += 1
        return Pending(fut, pl.reply_ok({"accepted": True, "verb": verb, "applied": "at the next tick"}))

    @staticmethod
    def reply(res: bytes | Pending, wait: bool, timeout: float | None = None) -> bytes:
        """The reply to a submission: the outcome (waiting up to `timeout`, default 1 s) when `wait`, else
        (lock-step: the caller is the loop's own thread) the 'accepted' reply."""
        if isinstance(res, bytes):
            return res
        if wait:
            try:
                return res.future.result(timeout=1.0 if timeout is None else timeout)
            except Exception:
                return res.accepted
        return res.accepted

    def drain(self) -> Iterator[tuple[str, dict, Future]]:
        """The queued commands in order, each removed as it is taken (the loop's thread)."""
        while self._q:
            yield self._q.popleft()
