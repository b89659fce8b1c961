"""A model run -> what tcpdump on each host and a logic analyzer would have recorded.

``plant.pcap`` (plant clock = true time): every plant send ``P_k`` at ``t_PO``
and every controller reply that reaches the plant host, at its arrival
(including replies then dropped at the full application buffer; the capture
sees them, the application does not).  ``controller.pcap`` (controller clock):
every ``P_k`` that reaches the controller host, at ``t_PD`` (including buffer
drops), and every reply ``R_j`` at its send time.  The same frame bytes appear
in both captures, as on a switched link.  Capture timestamps are
``start_ns + model time`` in the capturing host's clock.

The scope trace is the controller's GPIO, high from the start of each control
step to the reply's send, on the controller's oscillator: the controller's
clock without its steps (a step moves the reading, not the crystal), minus
the analyzer's own zero, a little before the first step.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import pandas as pd

from ..errors import ParameterError
from ..rig import RigProfile
from .background import BgFlow, background_flows
from .frames import FrameBatch, MergedFrames, merge_batches, set_ipv4_ids, udp_batch
from .mavlink import hil_actuator_payloads, hil_sensor_payloads
from .payload import build_payloads
from .scope import pulse_transitions
from .tcpstream import Messages, tcp_connection
from .villas import samples as villas_samples

KIND_P = 1  # plant -> controller rig packet
KIND_R = 2  # controller -> plant rig packet

PLANT_MAC = "00:1b:21:3a:4f:10"       # an Intel NIC in the simulation PC
CONTROLLER_MAC = "c8:a0:30:b1:5e:42"  # a TI OUI, as on a BeagleBone Black
LOOPBACK_MAC = "00:00:00:00:00:00"

I64 = npt.NDArray[np.int64]


@dataclass(frozen=True)
class SynthOptions:
    """How a model run is turned into files.

    Attributes
    ----------
    start_ns : int
        Epoch time (ns) of true time 0, the plant's tick 0.
    background : bool
        Add unrelated traffic (ARP, NTP, DNS, mDNS, SSDP).
    scope : bool
        Produce the GPIO trace.
    precision : {"ns", "us"}
        Timestamp resolution of the written captures.
    fmt : {"pcap", "pcapng"}
        Capture file format.
    scope_pretrigger_ns : int or None
        Scope zero this long before the first step starts; None = drawn from
        the seed, 0.2-2 ms.
    lockstep : bool
        MAVLink profiles: replies carry the simulator's time (PX4 SITL's lockstep);
        False: the board's own clock (HITL), see :mod:`hiltime.synth.mavlink`.
    """

    start_ns: int = 1_748_858_400_000_000_000  # 2025-06-02T10:00:00Z
    background: bool = True
    scope: bool = True
    precision: str = "ns"
    fmt: str = "pcap"
    scope_pretrigger_ns: int | None = None
    lockstep: bool = True


@dataclass
class CapturePair:
    """Both captures (timestamps are epoch ns in each host's clock) and the scope trace.

    Attributes
    ----------
    plant, controller : MergedFrames
        Frames in capture order, with ``kind`` 1 = plant->controller rig
        packet, 2 = controller->plant rig packet, >= 10 background.
    plant_index, controller_index : int64[n]
        Per frame, the plant round (``kind`` 1) or controller tick (``kind``
        2) it carries; -1 for background.
    scope_t_ns, scope_level : int64[m], uint8[m]
        Scope transitions relative to the scope's zero (row 0 is the initial
        state at 0); empty when the scope is off.
    scope_zero_local_ns : int
        The controller oscillator's reading (model time, no epoch) at the
        scope's zero.
    macs : dict
        The Ethernet address of each host.
    counts : dict
        Frame counts per capture and kind.
    """

    plant: MergedFrames
    controller: MergedFrames
    plant_index: I64
    controller_index: I64
    scope_t_ns: I64
    scope_level: npt.NDArray[np.uint8]
    scope_zero_local_ns: int
    macs: dict[str, str]
    counts: dict[str, int] = field(default_factory=dict)

    def to_pandas(self, role: str = "plant") -> pd.DataFrame:
        """One row per frame of the ``role`` ("plant" / "controller") capture:
        ``ts_ns`` (epoch ns), ``kind``, ``index`` (round or tick, -1 background), ``length``."""
        if role not in ("plant", "controller"):
            raise ParameterError(f"role must be 'plant' or 'controller', got {role!r}")
        frames = self.plant if role == "plant" else self.controller
        index = self.plant_index if role == "plant" else self.controller_index
        return pd.DataFrame({"ts_ns": frames.ts_ns, "kind": frames.kind, "index": index, "length": np.diff(frames.offsets)})


def host_macs(rig: RigProfile) -> dict[str, str]:
    """Ethernet addresses: zeros on loopback (as Linux ``lo`` captures show), NIC OUIs otherwise."""
    import ipaddress

    if ipaddress.ip_address(rig.plant.address).is_loopback or ipaddress.ip_address(rig.controller.address).is_loopback:
        return {"plant": LOOPBACK_MAC, "controller": LOOPBACK_MAC}
    return {"plant": PLANT_MAC, "controller": CONTROLLER_MAC}


def _ids(rng: np.random.Generator, send_times: list[I64]) -> list[npt.NDArray[np.int64]]:
    """One host's IP IDs: a counter from a random start, in the order of its sends."""
    allt = np.concatenate(send_times) if send_times else np.zeros(0, np.int64)
    order = np.argsort(allt, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.shape[0])
    ids = (int(rng.integers(0, 65536)) + rank) % 65536
    out, pos = [], 0
    for t in send_times:
        out.append(ids[pos : pos + t.shape[0]])
        pos += t.shape[0]
    return out


def _col(table: dict[str, np.ndarray], name: str) -> np.ndarray:
    try:
        return np.asarray(table[name])
    except KeyError:
        raise ParameterError(f"model result has no column {name!r}") from None


def build_capture_pair(rig: RigProfile, result: Any, seed: int, options: SynthOptions | None = None) -> CapturePair:
    """Turn a :class:`hiltime.model.ModelResult` into a :class:`CapturePair`.

    Parameters
    ----------
    rig : RigProfile
        Addresses, ports and payload layouts.
    result : ModelResult
        ``rounds``, ``controller_ticks`` and ``trace`` (true-time ticks and
        execution times, and the clock model) of one run.
    seed : int
        Seeds payload filler, IP ID starts, background traffic and the scope zero.
    options : SynthOptions

    Examples
    --------
    >>> from hiltime.model import ModelConfig, simulate   # doctest: +SKIP
    >>> res = simulate(ModelConfig.from_rig(rig), 1000, seed=1)   # doctest: +SKIP
    >>> pair = build_capture_pair(rig, res, seed=1)   # doctest: +SKIP
    """
    opt = options or SynthOptions()
    rng = np.random.default_rng([int(seed), 0x5E17])
    rounds, ticks, trace = result.rounds, result.controller_ticks, result.trace
    clock = trace.clock
    macs = host_macs(rig)
    p, c = rig.plant, rig.controller

    # plant packets P_k: sent at t_PO (true = plant clock), arrive at t_PD (controller clock)
    k = _col(rounds, "round").astype(np.int64)
    t_po = _col(rounds, "t_PO").astype(np.int64)
    t_pd = _col(rounds, "t_PD").astype(np.int64)
    fwd_lost = _col(rounds, "fwd_lost").astype(bool)
    counters_p: dict[str, npt.ArrayLike] = {"round": k}
    if "consumed" in rounds:
        cons = np.asarray(rounds["consumed"], dtype=np.int64)  # seq of the reply in use at tick k
        if rig.controller_to_plant.get("seq") is None:
            # replies without seq: the plant can only report the round the applied reply carried
            # (as the real rig's plant does)
            used = _col(ticks, "round_used").astype(np.int64)
            cons = np.where((cons >= 0) & (cons < used.size), used[np.clip(cons, 0, max(used.size - 1, 0))], -1)
        counters_p["consumed"] = cons
    villas = rig.protocol == "villas"
    if villas:  # the origin timestamp: the plant's clock (true time) at its tick, on the capture's epoch
        origin = _col(rounds, "t_PI").astype(np.int64) + opt.start_ns
        pay_p = villas_samples(k, origin, rng)
    elif rig.messages is not None:
        pay_p = hil_sensor_payloads(k, rig.sample_time_ns, rig.messages.plant_to_controller, rng)
    else:
        pay_p = build_payloads(rig.plant_to_controller, counters_p, t_po, 0, rng)

    # replies R_j: sent at tick + exec (true), t_BO in the controller clock, arrive at arrival_true
    seq = _col(ticks, "seq").astype(np.int64)
    t_bo = _col(ticks, "t_BO").astype(np.int64)
    rev_lost = _col(ticks, "rev_lost").astype(bool)
    arrival = _col(ticks, "arrival_true").astype(np.int64)
    send_true = _col(ticks, "t_BO_true").astype(np.int64)
    used = _col(ticks, "round_used").astype(np.int64)
    if villas:
        # a looped-back VILLASnode path forwards the sample it used (sequence and origin kept);
        # before its first sample it has nothing to send
        sent = used >= 0
        seq, t_bo, rev_lost, arrival, send_true, used = (a[sent] for a in (seq, t_bo, rev_lost, arrival, send_true, used))
        pos = np.searchsorted(k, used)
        pay_r = villas_samples(used, origin[np.clip(pos, 0, max(k.size - 1, 0))], rng)
    elif rig.messages is not None:
        tick_local = _col(ticks, "t_BI").astype(np.int64)  # the board's time at each control step
        pay_r = hil_actuator_payloads(used, seq, tick_local, opt.lockstep, rig.sample_time_ns, rig.messages.controller_to_plant, rng)
    else:
        pay_r = build_payloads(rig.controller_to_plant, {"round": used, "seq": seq}, send_true, 1, rng)

    # background in true time, spanning the rig traffic with a little margin
    bg: list[BgFlow] = []
    if opt.background:
        lo = int(min(t_po.min(initial=0), send_true.min(initial=0))) - 300_000_000
        hi = int(max(t_po.max(initial=0), arrival.max(initial=0), send_true.max(initial=0))) + 300_000_000
        bg = background_flows(rig, lo, hi, rng, macs)

    # IP IDs per sending host, in the order of that host's sends (true time)
    rig_ids: dict[str, npt.NDArray[np.int64]] = {}
    for role, rig_send in (("plant", t_po), ("controller", send_true)):
        mine = [f for f in bg if f.sender == role]
        ids = _ids(rng, [rig_send] + [f.batch.ts_ns for f in mine])
        rig_ids[role] = ids[0]
        for f, i in zip(mine, ids[1:], strict=True):
            set_ipv4_ids(f.batch.rows, i)

    frames_p = udp_batch(t_po, pay_p, macs["plant"], macs["controller"], p.address, c.address, p.port, c.port, ip_id=rig_ids["plant"], kind=KIND_P)
    frames_r = udp_batch(send_true, pay_r, macs["controller"], macs["plant"], c.address, p.address, c.port, p.port, ip_id=rig_ids["controller"], kind=KIND_R)

    if rig.messages is not None and rig.messages.transport == "tcp":
        # one connection, a byte stream each way (nothing lost: simulate refuses wire loss over TCP)
        fwd = Messages(pay_p[~fwd_lost], k[~fwd_lost], t_po[~fwd_lost], np.asarray(clock.to_true(t_pd[~fwd_lost]), np.int64),
                       t_po[~fwd_lost], t_pd[~fwd_lost], KIND_P)
        rev = Messages(pay_r[~rev_lost], seq[~rev_lost], send_true[~rev_lost], arrival[~rev_lost], t_bo[~rev_lost],
                       arrival[~rev_lost], KIND_R)
        hosts = {"plant": (macs["plant"], p.address, p.port), "controller": (macs["controller"], c.address, c.port)}
        plant_batches, plant_idx_parts, ctrl_batches, ctrl_idx_parts = tcp_connection(
            fwd, rev, hosts, clock.to_local, np.random.default_rng([int(seed), 0x7C9]))
    else:
        plant_batches = [frames_p, FrameBatch(arrival[~rev_lost], frames_r.rows[~rev_lost], KIND_R)]
        ctrl_batches = [FrameBatch(t_pd[~fwd_lost], frames_p.rows[~fwd_lost], KIND_P), FrameBatch(t_bo, frames_r.rows, KIND_R)]
        plant_idx_parts = [k, seq[~rev_lost]]
        ctrl_idx_parts = [k[~fwd_lost], seq]
    for f in bg:
        if "plant" in f.seen_by:
            plant_batches.append(f.batch)
            plant_idx_parts.append(np.full(len(f.batch), -1, np.int64))
        if "controller" in f.seen_by:
            ctrl_batches.append(FrameBatch(np.asarray(clock.to_local(f.batch.ts_ns), np.int64), f.batch.rows, f.batch.kind))
            ctrl_idx_parts.append(np.full(len(f.batch), -1, np.int64))

    def merged(batches: list[FrameBatch], idx_parts: list[I64]) -> tuple[MergedFrames, I64]:
        batches = [FrameBatch(b.ts_ns + opt.start_ns, b.rows, b.kind) for b in batches]
        # the merge is stable, so an index array concatenated in batch order follows it
        ts = np.concatenate([b.ts_ns for b in batches])
        order = np.argsort(ts, kind="stable")
        return merge_batches(batches), np.concatenate(idx_parts)[order]

    plant, plant_index = merged(plant_batches, plant_idx_parts)
    controller, controller_index = merged(ctrl_batches, ctrl_idx_parts)

    scope_t = np.zeros(0, np.int64)
    scope_lv = np.zeros(0, np.uint8)
    zero_local = 0
    tick_true = _col(ticks, "t_BI_true").astype(np.int64)
    if opt.scope and tick_true.shape[0]:
        # the crystal: the controller clock without the reading's steps (every step, a
        # VILLAS path's silent ones before its first sample too)
        s = np.asarray(clock.oscillator(tick_true), np.int64)
        e = np.asarray(clock.oscillator(_col(ticks, "t_BO_true").astype(np.int64)), np.int64)
        e[:-1] = np.minimum(e[:-1], s[1:])  # an overrunning step: the pin drops as the next one starts
        pre = opt.scope_pretrigger_ns if opt.scope_pretrigger_ns is not None else int(rng.integers(200_000, 2_000_000))
        if pre <= 0:
            raise ParameterError(f"scope pre-trigger must be > 0 ns, got {pre}")
        zero_local = int(s[0]) - pre
        scope_t, scope_lv = pulse_transitions(s, e, zero_local)

    counts = {
        "plant_frames": len(plant),
        "plant_rig_fwd": int(np.count_nonzero(plant.kind == KIND_P)),
        "plant_rig_rev": int(np.count_nonzero(plant.kind == KIND_R)),
        "plant_background": int(np.count_nonzero(plant.kind >= 10)),
        "controller_frames": len(controller),
        "controller_rig_fwd": int(np.count_nonzero(controller.kind == KIND_P)),
        "controller_rig_rev": int(np.count_nonzero(controller.kind == KIND_R)),
        "controller_background": int(np.count_nonzero(controller.kind >= 10)),
        "scope_rows": int(scope_t.shape[0]),
    }
    return CapturePair(plant, controller, plant_index, controller_index, scope_t, scope_lv, zero_local, macs, counts)
