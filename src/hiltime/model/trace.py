"""Stage 1 of the model: a :class:`Trace`, everything the queue core needs.

A trace holds, in TRUE (reference) time, int64 ns: the tick times of both hosts,
their execution times, the arrival time of every plant packet at the controller
host and the (effective) delivery time of every controller reply, and the lost
flags.  :func:`generate_trace` draws one from a :class:`ModelConfig` and a seed;
:func:`trace_from_measurements` builds one from measured arrays (replay).

Examples
--------
>>> from hiltime.model import ModelConfig
>>> tr = generate_trace(ModelConfig(5_000_000, 5_000_000), n_rounds=100, seed=1)
>>> len(tr.plant_tick_ns), len(tr.ctrl_tick_ns) > 100
(100, True)
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from ..errors import ParameterError
from .clock import ClockModel
from .config import ModelConfig
from .effects import STAGES, TraceDraft

I64 = npt.NDArray[np.int64]
B = npt.NDArray[np.bool_]

# Controller ticks run this many controller periods past the last plant tick,
# plus the longest bounded delay, so that late rounds can still be answered.
MARGIN_PERIODS = 4


@dataclass
class Trace:
    """The inputs of the queue core, all int64 ns in true (reference) time.

    Attributes
    ----------
    plant_tick_ns : int64[Np]
        True times of plant ticks (plant clock = true clock).
    plant_exec_ns : int64[Np]
        Plant sends packet k at ``plant_tick_ns[k] + plant_exec_ns[k]``.
    fwd_arrival_ns : int64[Np]
        True arrival time of packet k at the controller host (for a lost packet:
        when it would have arrived).
    fwd_lost : bool[Np]
        Packet k is lost on the wire.
    ctrl_tick_ns, ctrl_exec_ns : int64[Nc]
        Controller ticks and the time from tick j to the send of reply j.
    rev_delay_ns : int64[Nc]
        Effective delivery time of reply j (after the FIFO-wire rule):
        arrival = send + delay.
    rev_lost : bool[Nc]
    clock : ClockModel
        To express controller-side times in the controller's clock.
    """

    plant_tick_ns: I64
    plant_exec_ns: I64
    fwd_arrival_ns: I64
    fwd_lost: B
    ctrl_tick_ns: I64
    ctrl_exec_ns: I64
    rev_delay_ns: I64
    rev_lost: B
    clock: ClockModel = field(default_factory=ClockModel)

    def __post_init__(self) -> None:
        for name in ("plant_tick_ns", "plant_exec_ns", "fwd_arrival_ns", "ctrl_tick_ns", "ctrl_exec_ns", "rev_delay_ns"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.int64))
        for name in ("fwd_lost", "rev_lost"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=np.bool_))
        self.validate()

    @property
    def n_rounds(self) -> int:
        return len(self.plant_tick_ns)

    @property
    def n_ctrl(self) -> int:
        return len(self.ctrl_tick_ns)

    @property
    def plant_send_ns(self) -> I64:
        return self.plant_tick_ns + self.plant_exec_ns

    @property
    def ctrl_send_ns(self) -> I64:
        return self.ctrl_tick_ns + self.ctrl_exec_ns

    @property
    def rev_arrival_ns(self) -> I64:
        """True arrival time of reply j at the plant host (would-be time if lost)."""
        return self.ctrl_tick_ns + self.ctrl_exec_ns + self.rev_delay_ns

    def head(self, n_rounds: int) -> Trace:
        """The first ``n_rounds`` plant rounds and the controller ticks up to the
        same margin past the last of them that :func:`generate_trace` uses."""
        n = max(1, min(int(n_rounds), self.n_rounds))
        if self.n_rounds > 1 and self.n_ctrl > 1:
            period = int(max(self.plant_tick_ns[1] - self.plant_tick_ns[0], self.ctrl_tick_ns[1] - self.ctrl_tick_ns[0]))
        else:
            period = 0
        end = int(self.plant_tick_ns[n - 1]) + MARGIN_PERIODS * period
        m = max(1, int(np.searchsorted(self.ctrl_tick_ns, end, side="right")))
        return Trace(self.plant_tick_ns[:n], self.plant_exec_ns[:n], self.fwd_arrival_ns[:n], self.fwd_lost[:n],
                     self.ctrl_tick_ns[:m], self.ctrl_exec_ns[:m], self.rev_delay_ns[:m], self.rev_lost[:m],
                     self.clock)

    @property
    def in_order(self) -> bool:
        """True if no packet overtakes another on either wire: the arrivals of the
        packets that are not lost are nondecreasing in seq."""
        fa = self.fwd_arrival_ns[~self.fwd_lost]
        ra = self.rev_arrival_ns[~self.rev_lost]
        return bool(np.all(fa[1:] >= fa[:-1]) and np.all(ra[1:] >= ra[:-1]))

    def validate(self) -> None:
        """Raise :class:`ParameterError` if the arrays cannot describe a run."""
        np_, nc = len(self.plant_tick_ns), len(self.ctrl_tick_ns)
        for name, n in (("plant_exec_ns", np_), ("fwd_arrival_ns", np_), ("fwd_lost", np_),
                        ("ctrl_exec_ns", nc), ("rev_delay_ns", nc), ("rev_lost", nc)):
            if len(getattr(self, name)) != n:
                raise ParameterError(f"trace: {name}: length {len(getattr(self, name))}, expected {n}")
        for name in ("plant_tick_ns", "ctrl_tick_ns"):
            t = getattr(self, name)
            if len(t) > 1 and not np.all(np.diff(t) > 0):
                i = int(np.argmin(np.diff(t) > 0))
                raise ParameterError(f"trace: {name}: tick {i + 1} is not after tick {i}")
        for name in ("plant_exec_ns", "ctrl_exec_ns"):
            x = getattr(self, name)
            if len(x) and x.min() < 0:
                raise ParameterError(f"trace: {name}: negative execution time at index {int(np.argmin(x))}")
        # A packet cannot arrive at the instant it is sent (that would let a reply
        # reach the tick that caused it): delivery >= 1 ns.
        send = self.plant_send_ns
        bad = self.fwd_arrival_ns <= send
        if bad.any():
            raise ParameterError(f"trace: fwd_arrival_ns: packet {int(np.argmax(bad))} arrives before it is sent")
        bad = self.rev_delay_ns < 1
        if bad.any():
            raise ParameterError(f"trace: rev_delay_ns: reply {int(np.argmax(bad))} has delivery time < 1 ns")


def _rng(seed: int, label: str, index: int = 0) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=(zlib.crc32(label.encode()), index)))


def _fifo(send: I64, delay: I64) -> I64:
    """Arrival times on a FIFO wire: a_k = max(send_k + d_k, a_{k-1})."""
    return np.maximum.accumulate(send + delay) if len(send) else send + delay


def generate_trace(config: ModelConfig, n_rounds: int, seed: int) -> Trace:
    """Draw a trace of ``n_rounds`` plant rounds from ``config`` and ``seed``.

    Plant tick k is at ``k * plant_period_ns``.  Controller tick 0 is at
    ``controller_phase_ns`` (true) and tick j where the controller's oscillator has
    advanced ``j * controller_period_ns`` (so clock steps do not move ticks).
    Controller ticks cover the plant's span plus a margin.

    Examples
    --------
    >>> from hiltime.model import ModelConfig
    >>> generate_trace(ModelConfig(5_000_000, 5_000_000), 10, seed=0).plant_tick_ns[:3].tolist()
    [0, 5000000, 10000000]
    """
    if isinstance(n_rounds, bool) or not isinstance(n_rounds, int | np.integer) or n_rounds < 1:
        raise ParameterError(f"model: n_rounds: must be an integer >= 1, got {n_rounds!r}")
    config.validate()
    n = int(n_rounds)
    comps = config.components()
    by_stage = {s: [(i, c) for i, c in enumerate(comps) if c.stage == s] for s in STAGES}
    # a stall holds a tick that is already due (jittered or not): stalls run last in their stage
    by_stage["ticks"].sort(key=lambda ic: ic[1].name == "stall")
    tp, tc = int(config.plant_period_ns), int(config.controller_period_ns)
    bounded = [d.max_ns() for d in (config.delivery_fwd, config.delivery_rev, config.exec_plant)]
    extra = int(sum(b for b in bounded if np.isfinite(b)))
    phase = int(config.controller_phase_ns)
    longer = 0  # a stalled plant that skips ticks runs longer: then the controller's ticks are redrawn

    def run_on(stage: str, d: TraceDraft) -> None:
        for i, c in by_stage[stage]:
            c.apply_trace(d, _rng(seed, c.name, i), config)

    for _ in range(16):
        draft = TraceDraft(n_rounds=n, clock=ClockModel(offset_ns=config.clock.offset_ns))
        run_on("clock", draft)
        clock = draft.clock
        # ticks
        draft.plant_tick_ns = np.arange(n, dtype=np.int64) * tp
        end_true = int(draft.plant_tick_ns[-1]) + MARGIN_PERIODS * max(tp, tc) + extra + longer
        osc0 = int(clock.oscillator(np.array([phase]))[0])
        osc_end = int(clock.oscillator(np.array([max(end_true, phase)]))[0])
        nc = max((osc_end - osc0) // tc + 1, 1)
        ctrl = clock.oscillator_to_true(osc0 + np.arange(nc, dtype=np.int64) * tc)
        ctrl[0] = phase
        draft.ctrl_tick_ns = ctrl
        run_on("ticks", draft)
        # the margin of MARGIN_PERIODS periods may shrink by one (tick jitter stays below half a period)
        short = int(draft.plant_tick_ns[-1]) - (n - 1) * tp
        if short <= longer + max(tp, tc):
            break
        longer = short + max(tp, tc)
    nc = len(draft.ctrl_tick_ns)
    # exec
    draft.plant_exec_ns = config.exec_plant.sample(_rng(seed, "exec-plant"), n)
    draft.ctrl_exec_ns = config.exec_controller.sample(_rng(seed, "exec-controller"), nc)
    run_on("exec", draft)
    # delivery (>= 1 ns: nothing arrives at the instant it is sent)
    draft.fwd_delay_ns = config.delivery_fwd.sample(_rng(seed, "delivery-fwd"), n)
    draft.rev_delay_ns = config.delivery_rev.sample(_rng(seed, "delivery-rev"), nc)
    run_on("delivery", draft)
    draft.fwd_delay_ns = np.maximum(draft.fwd_delay_ns, 1)
    draft.rev_delay_ns = np.maximum(draft.rev_delay_ns, 1)
    # loss
    draft.fwd_lost = np.zeros(n, dtype=np.bool_)
    draft.rev_lost = np.zeros(nc, dtype=np.bool_)
    run_on("loss", draft)
    # wire
    run_on("wire", draft)
    fsend = draft.plant_tick_ns + draft.plant_exec_ns
    fwd_arr = _fifo(fsend, draft.fwd_delay_ns) if draft.fifo_fwd else fsend + draft.fwd_delay_ns
    rsend = draft.ctrl_tick_ns + draft.ctrl_exec_ns
    rev_arr = _fifo(rsend, draft.rev_delay_ns) if draft.fifo_rev else rsend + draft.rev_delay_ns
    return Trace(
        plant_tick_ns=draft.plant_tick_ns,
        plant_exec_ns=draft.plant_exec_ns,
        fwd_arrival_ns=fwd_arr,
        fwd_lost=draft.fwd_lost,
        ctrl_tick_ns=draft.ctrl_tick_ns,
        ctrl_exec_ns=draft.ctrl_exec_ns,
        rev_delay_ns=rev_arr - rsend,
        rev_lost=draft.rev_lost,
        clock=clock,
    )


def _one_of(a: npt.ArrayLike | None, b: npt.ArrayLike | None, names: str) -> tuple[I64 | None, I64 | None]:
    if (a is None) == (b is None):
        raise ParameterError(f"replay: give exactly one of {names}")
    return (None if a is None else np.asarray(a, dtype=np.int64)), (None if b is None else np.asarray(b, dtype=np.int64))


def trace_from_measurements(
    *,
    plant_tick_ns: npt.ArrayLike,
    ctrl_tick_ns: npt.ArrayLike,
    plant_send_ns: npt.ArrayLike | None = None,
    plant_exec_ns: npt.ArrayLike | None = None,
    fwd_arrival_ns: npt.ArrayLike | None = None,
    fwd_delay_ns: npt.ArrayLike | None = None,
    ctrl_send_ns: npt.ArrayLike | None = None,
    ctrl_exec_ns: npt.ArrayLike | None = None,
    rev_arrival_ns: npt.ArrayLike | None = None,
    rev_delay_ns: npt.ArrayLike | None = None,
    clock: ClockModel | None = None,
    controller_times: str = "local",
    fwd_lost: npt.ArrayLike | None = None,
    rev_lost: npt.ArrayLike | None = None,
) -> Trace:
    """Build a trace from measured times (replay of a capture through the model).

    For each host give the tick times and either the send times or the execution
    times; for each direction either the arrival times or the delivery times.
    Plant-side times (``plant_tick_ns``, ``plant_send_ns``, ``rev_arrival_ns``) are
    in the plant clock (= true time).  Controller-side times (``fwd_arrival_ns``,
    ``ctrl_tick_ns``, ``ctrl_send_ns``) are in the controller clock when
    ``controller_times="local"`` (converted with ``clock.to_true``) or already in
    true time with ``"true"``.  Durations (exec, delivery) are taken as true
    durations, and a measured delivery time already contains any link queueing
    (arrival = send + delay, no FIFO rule applied).  Without ``fwd_lost`` /
    ``rev_lost``, an arrival (or delay) of -1 means lost; a lost packet is placed
    1 ns after its send.

    Examples
    --------
    >>> tr = trace_from_measurements(plant_tick_ns=[0, 5000], plant_send_ns=[10, 5010],
    ...     fwd_arrival_ns=[200, -1], ctrl_tick_ns=[300, 5300], ctrl_send_ns=[320, 5320],
    ...     rev_arrival_ns=[520, 5520], controller_times="true")
    >>> tr.fwd_lost.tolist(), tr.rev_delay_ns.tolist()
    ([False, True], [200, 200])
    >>> trace_from_measurements(plant_tick_ns=[0], plant_exec_ns=[10], fwd_delay_ns=[190],
    ...     ctrl_tick_ns=[300], ctrl_exec_ns=[20], rev_delay_ns=[200]).fwd_arrival_ns.tolist()
    [200]
    """
    if controller_times not in ("local", "true"):
        raise ParameterError(f"replay: controller_times must be 'local' or 'true', got {controller_times!r}")
    clk = clock if clock is not None else ClockModel()
    local = controller_times == "local"
    pt = np.asarray(plant_tick_ns, dtype=np.int64)
    ct = np.asarray(ctrl_tick_ns, dtype=np.int64)
    ps, pe = _one_of(plant_send_ns, plant_exec_ns, "plant_send_ns, plant_exec_ns")
    fa, fd = _one_of(fwd_arrival_ns, fwd_delay_ns, "fwd_arrival_ns, fwd_delay_ns")
    cs, ce = _one_of(ctrl_send_ns, ctrl_exec_ns, "ctrl_send_ns, ctrl_exec_ns")
    ra, rd = _one_of(rev_arrival_ns, rev_delay_ns, "rev_arrival_ns, rev_delay_ns")
    for name, a, ref in (("plant_send_ns", ps, pt), ("plant_exec_ns", pe, pt), ("fwd_arrival_ns", fa, pt),
                         ("fwd_delay_ns", fd, pt), ("ctrl_send_ns", cs, ct), ("ctrl_exec_ns", ce, ct),
                         ("rev_arrival_ns", ra, ct), ("rev_delay_ns", rd, ct)):
        if a is not None and a.shape != ref.shape:
            raise ParameterError(f"replay: {name}: shape {a.shape} does not match {ref.shape}")
    fwd_given = fa if fa is not None else fd
    rev_given = ra if ra is not None else rd
    assert fwd_given is not None and rev_given is not None
    fl = (fwd_given == -1) if fwd_lost is None else np.asarray(fwd_lost, dtype=np.bool_)
    rl = (rev_given == -1) if rev_lost is None else np.asarray(rev_lost, dtype=np.bool_)
    if fl.shape != pt.shape or rl.shape != ct.shape:
        raise ParameterError("replay: fwd_lost / rev_lost: shape does not match the ticks")
    if local:
        ct = clk.to_true(ct)
    if ps is not None:
        psend = ps
    else:
        assert pe is not None
        psend = pt + pe
    if cs is not None:
        csend = clk.to_true(cs) if local else cs
    else:
        assert ce is not None
        csend = ct + ce
    if fa is not None:
        farr = np.where(fl, psend + 1, clk.to_true(fa) if local else fa)
    else:
        assert fd is not None
        farr = np.where(fl, psend + 1, psend + fd)
    if ra is not None:
        rdel = np.where(rl, 1, ra - csend)
    else:
        assert rd is not None
        rdel = np.where(rl, 1, rd)
    return Trace(
        plant_tick_ns=pt,
        plant_exec_ns=psend - pt,
        fwd_arrival_ns=farr,
        fwd_lost=fl,
        ctrl_tick_ns=ct,
        ctrl_exec_ns=csend - ct,
        rev_delay_ns=rdel,
        rev_lost=rl,
        clock=clk,
    )
