"""Adversarial frame streams against both link nodes (hypothesis state machines, seeded and bounded).

GN&C side: genuine fixes interleaved with far jumps (CRC-valid frames with a seq outside the window and an
implausible exposure time), replays of old fixes (single and runs), MOC restarts (seq back to 0, with or
without the announcing heartbeat), reordered pairs, NaN receive stamps, classic (non-FD) frames and a
``recv`` that raises. Asserted after every step: the books are exact (every frame received has exactly
one outcome), and every genuine fix sent after an injection is delivered once (at most
``resync_frames - 1`` of them held while a silent restart is being confirmed, delivered with the next).

MOC side: commands and state hints interleaved with replays of older ones, far-future hints, classic
frames, a GN&C that restarts its command counter, and ``recv``/``send`` raising OSError. Asserted: the
mode is the newest genuine command's, the hint is the newest genuine one, and the books are exact.
"""

from __future__ import annotations

import collections

import can
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from edl.avionics import (
    CommandFrame,
    FixFrame,
    GncAdapter,
    MocNode,
    Mode,
    RejectReason,
    StateHintFrame,
    StatusFrame,
    default_codec,
)

CODEC = default_codec()
MS = 1_000_000
SETTINGS = settings(
    derandomize=True,
    max_examples=60,
    stateful_step_count=25,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


class QueueBus(can.BusABC):
    """An in-memory bus: ``push`` queues frames for ``recv``; ``fail_recv``/``fail_send`` raise OSError."""

    def __init__(self):
        self.q: collections.deque[can.Message] = collections.deque()
        self.sent: list[can.Message] = []
        self.fail_recv = 0
        self.fail_send = 0
        super().__init__(channel="queue")

    def push(self, msg: can.Message) -> None:
        self.q.append(msg)

    def recv(self, timeout=None):
        if self.fail_recv:
            self.fail_recv -= 1
            raise OSError(105, "No buffer space available")
        return self.q.popleft() if self.q else None

    def _recv_internal(self, timeout):  # pragma: no cover - recv is overridden
        return None, False

    def send(self, msg, timeout=None):
        if self.fail_send:
            self.fail_send -= 1
            raise OSError(100, "Network is down")
        self.sent.append(msg)


def _classic(msg: can.Message) -> can.Message:
    return can.Message(
        arbitration_id=msg.arbitration_id,
        data=bytes(msg.data),
        is_extended_id=False,
        is_fd=False,
        timestamp=msg.timestamp,
    )


# ------------------------------------------------------------------------------------------- GN&C
class GncUnderAttack(RuleBasedStateMachine):
    def __init__(self):
        super().__init__()
        self.t = 1_000 * MS
        self.bus = QueueBus()
        self.gnc = GncAdapter(self.bus, lambda: self.t)
        self.seq = 0  # the MOC's next fix seq
        self.status_seq = 0
        self.history: list[can.Message] = []  # genuine fix frames sent (for replays)
        self.owed: dict[int, int] = {}  # t_exposure_ns -> seq of genuine fixes not yet delivered
        self.exempt: set[int] = set()  # t_exposure_ns of genuine fixes rejected by design (reordered)
        self.unconfirmed: set[int] = set()  # held fixes of a stream restarted again before confirmed
        self.seq_uses: collections.Counter[int] = collections.Counter()  # genuine fixes sent per seq
        self.delivered: list[int] = []

    def teardown(self):
        self.bus.shutdown()

    # ------------------------------------------------------------------ frame makers
    def _fix(self, seq: int, t_exp: int) -> can.Message:
        return CODEC.encode(FixFrame(seq, 0, 7, 1.5, -2.25, 20.0, 1, 0, t_exp), timestamp_s=self.t / 1e9)

    def _genuine(self) -> can.Message:
        self.t += MS
        t_exp = self.t - MS // 2
        msg = self._fix(self.seq, t_exp)
        self.seq_uses[self.seq] += 1
        self.seq = (self.seq + 1) & 0xFFFF
        self.history.append(msg)
        self.owed[t_exp] = CODEC.decode(msg).seq
        return msg

    def _deliver(self, *msgs: can.Message) -> None:
        for m in msgs:
            self.bus.push(m)
        for m in self.gnc.poll():
            self.delivered.append(m.t_exposure_ns)
            self.owed.pop(m.t_exposure_ns, None)
            self.unconfirmed.discard(m.t_exposure_ns)

    # ------------------------------------------------------------------ rules
    @rule(n=st.integers(1, 8))
    def genuine_fixes(self, n):
        self._deliver(*(self._genuine() for _ in range(n)))

    @rule()
    def heartbeat(self):
        self._deliver(
            CODEC.encode(
                StatusFrame(self.status_seq, Mode.TRACK, 0, 0, 0, 0, self.seq, 0, 0, 0, 0),
                timestamp_s=self.t / 1e9,
            )
        )
        self.status_seq = (self.status_seq + 1) & 0xFF

    @rule(offset=st.integers(1025, 64511), t_exp=st.sampled_from([0, 2**63, 2**64 - 1]))
    def far_jump(self, offset, t_exp):
        """A CRC-valid fix with a seq far outside the window (and an implausible time stamp)."""
        self._deliver(self._fix((self.seq + offset) & 0xFFFF, t_exp))

    @precondition(lambda self: self.history)
    @rule(data=st.data(), run=st.integers(1, 4))
    def replay(self, data, run):
        """Old genuine frames again (a recorded run of up to 4 consecutive ones)."""
        i = data.draw(st.integers(0, len(self.history) - 1))
        self._deliver(*self.history[i : i + run])

    @rule(announce=st.booleans(), start=st.sampled_from([0, 0, 1, 40000]))
    def moc_restart(self, announce, start):
        """The MOC reboots: seq (and the heartbeat's seq) restart; its first heartbeat may be lost."""
        if self.gnc.stats.fix_held:
            # the unconfirmed stream ends here: its held fixes cannot be told from a forged run any more
            # (fewer than resync_frames, never announced); they may end SEQ_JUMP, but never twice delivered
            self.unconfirmed.update(self.owed)
            self.owed.clear()
        self.seq = start
        self.status_seq = 0
        if announce:
            self.heartbeat()

    @rule()
    def reordered_pair(self):
        a, b = self._genuine(), self._genuine()
        late, late_seq = CODEC.decode(a).t_exposure_ns, CODEC.decode(a).seq
        rej = self.gnc.stats.fix_rejected
        before = rej[RejectReason.OUT_OF_ORDER], rej[RejectReason.DUPLICATE]
        self._deliver(b, a)
        # held (a silent restart being confirmed): the chain sorts the pair and delivers both later
        if late in self.owed and not self.gnc.stats.fix_held:
            # rejected by design (accept_out_of_order=False), and counted so; a late fix whose seq was
            # already used before a silent restart cannot be told from a replay of that one: DUPLICATE
            got = rej[RejectReason.OUT_OF_ORDER] - before[0], rej[RejectReason.DUPLICATE] - before[1]
            assert got == (1, 0) or (self.seq_uses[late_seq] > 1 and got == (0, 1)), got
            self.exempt.add(late)
            del self.owed[late]

    @rule()
    def nan_receive_stamp(self):
        msg = self._genuine()
        msg.timestamp = float("nan")
        n = self.gnc.stats.rx_time_invalid
        self._deliver(msg)
        assert self.gnc.stats.rx_time_invalid == n + 1

    @precondition(lambda self: self.history)
    @rule()
    def classic_frame(self):
        n = self.gnc.stats.fix_rejected[RejectReason.MALFORMED]
        self._deliver(_classic(self.history[-1]))
        assert self.gnc.stats.fix_rejected[RejectReason.MALFORMED] == n + 1

    @rule()
    def recv_raises(self):
        n = self.gnc.stats.rx_errors
        self.bus.fail_recv = 1
        self._deliver()
        assert self.gnc.stats.rx_errors == n + 1

    # ------------------------------------------------------------------ invariants
    @invariant()
    def books_exact(self):
        s = self.gnc.stats
        assert s.frames_received == s.frames_accounted
        assert s.internal_errors == 0

    @invariant()
    def genuine_fixes_delivered(self):
        # nothing owed but the frames held while a silent restart is confirmed, and those are held
        assert len(self.owed) <= self.gnc.config.resync_frames - 1
        assert len(self.owed) <= self.gnc.stats.fix_held
        assert len(self.delivered) == len(set(self.delivered))  # no replay delivered twice
        assert not set(self.delivered) & self.exempt


GncUnderAttack.TestCase.settings = SETTINGS
TestGncUnderAttack = GncUnderAttack.TestCase


# ------------------------------------------------------------------------------------------- MOC
class NullProcessor:
    def __call__(self, image, t_exposure_ns):
        return []


class MocUnderAttack(RuleBasedStateMachine):
    def __init__(self):
        super().__init__()
        self.t = 10_000 * MS
        self.bus = QueueBus()
        self.moc = MocNode(self.bus, NullProcessor(), lambda: self.t)
        self.cmd_seq = 0
        self.hint_seq = 0
        self.cmds: list[can.Message] = []
        self.hints: list[can.Message] = []
        self.want_mode = self.moc.mode
        self.want_hint_t: int | None = None

    def teardown(self):
        self.bus.shutdown()

    def _step(self, *msgs):
        for m in msgs:
            self.bus.push(m)
        self.t += MS
        self.moc.step()

    def _command(self, mode) -> can.Message:
        self.cmd_seq = (self.cmd_seq + 1) & 0xFF
        msg = CODEC.encode(CommandFrame(self.cmd_seq, Mode(mode), 0, 0, 0, 6.0))
        self.cmds.append(msg)
        return msg

    @rule(mode=st.sampled_from(list(Mode)))
    def command(self, mode):
        self._step(self._command(mode))
        self.want_mode = Mode(mode)

    @rule(dt=st.integers(0, 30 * MS))
    def hint(self, dt):
        t_state = self.t - dt
        msg = CODEC.encode(StateHintFrame(self.hint_seq, 1000.0, (1.0, 0.0, 0.0, 0.0), t_state))
        self.hint_seq = (self.hint_seq + 1) & 0xFF
        self.hints.append(msg)
        self._step(msg)
        if self.want_hint_t is None or t_state >= self.want_hint_t:
            self.want_hint_t = t_state

    @precondition(lambda self: self.cmds or self.hints)
    @rule(data=st.data())
    def replay_old(self, data):
        pool = self.cmds[:-1] + self.hints
        if pool:
            self._step(data.draw(st.sampled_from(pool)))

    # the node clock is read one step (1 ms) later: rel >= 52 ms is beyond hint_max_future_ns (50 ms)
    @rule(t_state=st.sampled_from([2**63, 2**64 - 1]), rel=st.integers(52 * MS, 10**12))
    def future_hint(self, t_state, rel):
        self._step(CODEC.encode(StateHintFrame(0, 5.0, (1.0, 0.0, 0.0, 0.0), t_state)))
        self._step(CODEC.encode(StateHintFrame(0, 5.0, (1.0, 0.0, 0.0, 0.0), self.t + rel)))

    @rule(mode=st.sampled_from(list(Mode)))
    def classic_command(self, mode):
        n = self.moc.counters.cmd_rejected
        self.cmd_seq = (self.cmd_seq + 1) & 0xFF
        self._step(_classic(CODEC.encode(CommandFrame(self.cmd_seq, Mode(mode), 0, 0, 0, 6.0))))
        assert self.moc.counters.cmd_rejected == n + 1

    @rule(modes=st.lists(st.sampled_from(list(Mode)), min_size=3, max_size=3))
    def gnc_restart(self, modes):
        """The GN&C reboots (command counter back to 0) and sends 3 commands: the last one rules."""
        self.cmd_seq = 0
        # commands carry no boot epoch: a replay of a command from before the restart whose seq is ahead
        # of the new counter cannot be told from a new command (documented limit): not replayed here
        self.cmds = []
        for m in modes:
            self._step(self._command(m))
        self.want_mode = Mode(modes[-1])

    @rule()
    def recv_and_send_raise(self):
        c = self.moc.counters
        rx, tx = c.rx_errors, c.tx_failures
        self.bus.fail_recv = self.bus.fail_send = 1
        self.moc._next_heartbeat = 0  # a heartbeat is due: its send raises
        self._step()
        assert c.rx_errors == rx + 1 and c.tx_failures == tx + 1

    @invariant()
    def books_exact(self):
        c = self.moc.counters
        assert c.rx_frames == c.rx_accounted
        assert c.rx_internal_errors == 0

    @invariant()
    def newest_wins(self):
        assert self.moc.mode is self.want_mode
        got = None if self.moc.hint is None else self.moc.hint.t_state_ns
        assert got == self.want_hint_t


MocUnderAttack.TestCase.settings = SETTINGS
TestMocUnderAttack = MocUnderAttack.TestCase


# ------------------------------------------------------------------------------------------- examples
def test_far_future_seq_does_not_poison_the_stream():
    """The measured defect: one CRC-valid fix with a far seq (itself rejected) used to turn the next 100
    genuine fixes into DUPLICATE and count 28 972 phantom lost fixes."""
    gnc = GncAdapter(None)
    t = 1_000 * MS

    def fix(seq, t_exp):
        return CODEC.encode(FixFrame(seq, 0, 1, 0.5, 0.5, 10.0, 1, 0, t_exp))

    for s in range(10):
        gnc.process(fix(s, t + s * MS), t_received_ns=t + s * MS + 1000)
    gnc.process(fix(10 + 28_972, 2**63), t_received_ns=t + 10 * MS)
    for s in range(10, 110):
        gnc.process(fix(s, t + s * MS), t_received_ns=t + s * MS + 1000)
    st_ = gnc.finalize()
    assert st_.fixes_accepted == 110 and st_.missing == 0 and st_.seq_resyncs == 0
    assert st_.fix_rejected == {RejectReason.SEQ_JUMP: 1}
    assert st_.frames_received == st_.frames_accounted == 111


def test_moc_restart_is_followed():
    """The measured defect: a MOC restart (seq back to 0) made the next 1000 genuine fixes DUPLICATE."""
    for announce in (True, False):
        gnc = GncAdapter(None)
        t = 1_000 * MS
        for s in range(1500):
            t += MS
            gnc.process(CODEC.encode(FixFrame(s, 0, 1, 0.5, 0.5, 10.0, 1, 0, t)), t_received_ns=t + 1000)
        if announce:
            gnc.process(
                CODEC.encode(StatusFrame(0, Mode.ACQUIRE, 0, 0, 0, 0, 0, 0, 0, 0, 0)), t_received_ns=t
            )
        for s in range(1000):
            t += MS
            gnc.process(CODEC.encode(FixFrame(s, 0, 1, 0.5, 0.5, 10.0, 1, 0, t)), t_received_ns=t + 1000)
        st_ = gnc.finalize()
        assert st_.fixes_accepted == 2500 and st_.seq_resyncs == 1 and not st_.fix_rejected
        assert st_.moc_restarts == int(announce)
        assert st_.frames_received == st_.frames_accounted


def test_moc_refuses_older_commands_and_future_hints():
    t = [10_000 * MS]
    with QueueBus() as bus:
        moc = MocNode(bus, NullProcessor(), lambda: t[0])
        track = CODEC.encode(CommandFrame(1, Mode.TRACK, 0, 0, 0, 6.0))
        safe = CODEC.encode(CommandFrame(2, Mode.SAFE, 0, 0, 0, 6.0))
        for m in (track, safe, track):
            bus.push(m)
        moc.step()
        assert moc.mode is Mode.SAFE and moc.counters.cmd_old == 1  # SAFE is not undone by the old TRACK
        good = CODEC.encode(StateHintFrame(0, 100.0, (1.0, 0.0, 0.0, 0.0), t[0] - MS))
        for m in (good, CODEC.encode(StateHintFrame(1, 5.0, (1.0, 0.0, 0.0, 0.0), 2**63))):
            bus.push(m)
        moc.step()
        assert moc.hint.t_state_ns == t[0] - MS and moc.counters.hints_future == 1
        t[0] += 1_000 * MS
        moc._next_heartbeat = 0
        moc.step()
        health = CODEC.decode(bus.sent[-1]).health
        assert health & 0x8  # HINT_STALE again once the genuine hint is old
        bus.push(_classic(safe))
        bus.fail_recv = 1
        moc.step()  # OSError from recv: counted, not raised
        moc.step()
        c = moc.counters
        assert c.rx_errors == 1 and c.cmd_rejected == 1 and c.rx_frames == c.rx_accounted == 6


def _fix_at(seq: int, t_exp: int) -> can.Message:
    return CODEC.encode(FixFrame(seq, 0, 1, 0.5, 0.5, 10.0, 1, 0, t_exp))


def test_replayed_run_after_a_resync_is_not_delivered_again():
    """The weakness the state machine found: after a resync has cleared the seen-seq history, a replayed
    run of recent genuine frames resynchronised the stream backwards and delivered those fixes again."""
    gnc = GncAdapter(None)
    t = 1_000 * MS
    sent = []
    for s in range(5):
        t += MS
        sent.append((_fix_at(s, t), t))
        gnc.process(sent[-1][0], t_received_ns=t + 1000)
    for s in range(40_000, 40_005):  # a silent jump (an outage of 39 995 fixes): resync after 3
        t += MS
        gnc.process(_fix_at(s, t), t_received_ns=t + 1000)
    assert gnc.stats.seq_resyncs == 1 and gnc.stats.fixes_accepted == 10
    for msg, _ in sent[1:4]:  # the old run again, consistent and fresh enough to pass the age check
        gnc.process(msg, t_received_ns=t + 2000)
    gnc.process(_fix_at(40_005, t + MS), t_received_ns=t + MS + 1000)
    st_ = gnc.finalize()
    assert st_.seq_resyncs == 1 and st_.fixes_accepted == 11
    assert st_.fix_rejected == {RejectReason.DUPLICATE: 3}
    assert [m.seq for m in gnc.measurements][-6:] == list(range(40_000, 40_006))
    assert st_.frames_received == st_.frames_accounted


def test_demo_accounting_balances_after_a_genuine_resync():
    from edl.avionics.demo import accounting
    from edl.avionics.moc_node import MocCounters

    gnc = GncAdapter(None)
    t = 1_000 * MS
    for s in list(range(10)) + list(range(2_000, 2_010)):  # 1990 fixes lost on the wire (> seq_window)
        t += MS
        gnc.process(_fix_at(s, t), t_received_ns=t + 1000)
    moc = MocCounters(fixes_generated=2_010, fixes_sent=2_010)
    acc = accounting(moc, gnc.finalize())
    assert gnc.stats.seq_resyncs == 1 and gnc.stats.resync_skipped == 1_990 and gnc.stats.fixes_accepted == 20
    assert acc["link_balanced"] and acc["moc_balanced"], acc


def test_heartbeat_seq_wrap_past_a_lost_255_is_not_a_restart():
    gnc = GncAdapter(None)

    def hb(seq):
        gnc.process(CODEC.encode(StatusFrame(seq, Mode.TRACK, 0, 0, 0, 0, 0, 0, 0, 0, 0)), t_received_ns=MS)

    for s in (252, 253, 254, 0, 1):  # 255 lost: a wrap, one heartbeat missing
        hb(s)
    assert gnc.stats.moc_restarts == 0 and gnc.stats.status_missing == 1
    for s in (2, 3, 0):  # back to 0 from 3: the MOC restarted
        hb(s)
    assert gnc.stats.moc_restarts == 1 and gnc.stats.status_missing == 1
