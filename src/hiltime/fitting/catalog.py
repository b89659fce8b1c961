"""The catalog of candidate effects that :func:`~hiltime.fitting.diagnose.diagnose` tries.

Each entry is one small class: ``present(cfg)`` (is the effect already in the model),
``propose(ctx, cfg)`` (look for evidence in the measurement; if there is some, fit the
effect's parameters and return one or more :class:`Proposal` — the model with the effect
added).  Diagnosis simulates each proposal and keeps the one that lowers the gap most.
Adding an effect = one class here + one entry in :data:`CATALOG`.

Names (kept stable): ``clock-drift``, ``clock-step``, ``drift-change``, ``buffer-depth``,
``delivery-tail``, ``wire-loss``, ``exec-overrun``, ``tick-jitter``, ``read-policy``,
``reordering``, ``stall``.

Examples
--------
>>> [c.name for c in CATALOG][:3]
['clock-drift', 'clock-step', 'drift-change']
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..model import ClockModel, Distribution, ModelConfig
from ..model.effects import (
    BufferDepth,
    DeliveryTail,
    ExecOverrun,
    ReadPolicy,
    Reordering,
    Stall,
    TickJitter,
)
from .basics import Basics
from .gap import tail_threshold
from .observe import Measurement
from .pieces import bunched, plant_lateness, tick_residuals, with_phase
from .stalls import controller_stalls, plant_stalls
from .uncertainty import binomial_se, median_se, quantile_se


@dataclass
class Proposal:
    """A candidate model: the effect's fitted ``params``, the ``config`` with it, the ``evidence``."""

    effect: str
    params: dict[str, Any]
    config: ModelConfig
    evidence: str
    #: the evidence is something the current model cannot produce at all (e.g. a tick a whole
    #: period late without a stall): named even when the events are too few to move the gap
    decisive: bool = False


@dataclass
class Context:
    """What a candidate may look at: the measurement and the shared basics."""

    m: Measurement
    basics: Basics


def _has(cfg: ModelConfig, name: str) -> bool:
    return any(e.name == name for e in cfg.effects)


def _spikes_extra(x: np.ndarray, base: float) -> Distribution:
    return Distribution.empirical(np.maximum(np.rint(x - base), 1).astype(np.int64))


class Candidate:
    """Base class: one entry of the catalog."""

    name: ClassVar[str] = ""
    #: parameters found by simulating alternatives (refitted after each later step)
    searched: ClassVar[bool] = False
    #: may be named again for another host (``present`` says when it is complete)
    repeatable: ClassVar[bool] = False

    def present(self, cfg: ModelConfig) -> bool:
        return _has(cfg, self.name)

    def remove(self, cfg: ModelConfig) -> ModelConfig:
        """``cfg`` without this effect (for refitting)."""
        return cfg.replace(effects=tuple(e for e in cfg.effects if e.name != self.name))

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        raise NotImplementedError


class ClockDriftC(Candidate):
    """The controller oscillator's rate error (the clock fit's mean drift)."""

    name = "clock-drift"

    def present(self, cfg: ModelConfig) -> bool:
        return cfg.clock.drift_ppm != 0.0 or bool(cfg.clock.drift_changes)

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        d = float(ctx.m.clock.drift_ppm)
        if d == 0.0:
            return []
        new = with_phase(cfg.replace(clock=ClockModel(
            offset_ns=cfg.clock.offset_ns, drift_ppm=d, steps=cfg.clock.steps)), ctx.basics.osc0_ns)
        return [Proposal(self.name, {"drift_ppm": d}, new, f"clock fit: offset changes at {d:.3f} ppm")]


class ClockStepC(Candidate):
    """Jumps of the controller clock's reading (the clock fit's steps)."""

    name = "clock-step"

    def present(self, cfg: ModelConfig) -> bool:
        return bool(cfg.clock.steps)

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        fit = ctx.m.clock
        if not fit.steps:
            return []
        steps = tuple((int(s.ref_time_ns) - ctx.m.t0_ns, int(s.size_ns)) for s in fit.steps)
        clk = ClockModel(offset_ns=cfg.clock.offset_ns, drift_ppm=cfg.clock.drift_ppm, steps=steps,
                                  drift_changes=cfg.clock.drift_changes)
        new = with_phase(cfg.replace(clock=clk), ctx.basics.osc0_ns)
        desc = ", ".join(f"{j / 1e6:+.3f} ms at {t / 1e9:.3f} s" for t, j in steps)
        return [Proposal(self.name, {"steps": [{"time_s": t / 1e9, "size_ns": j} for t, j in steps]}, new,
                         f"clock fit: the offset jumps {desc}")]


class DriftChangeC(Candidate):
    """The oscillator's rate error changes (segments of the clock fit with different drift)."""

    name = "drift-change"
    min_ppm: ClassVar[float] = 0.5

    def present(self, cfg: ModelConfig) -> bool:
        return bool(cfg.clock.drift_changes)

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        segs = list(ctx.m.clock.segments)
        if len(segs) < 2:
            return []
        changes = []
        prev = segs[0].drift_ppm
        for s in segs[1:]:
            if abs(s.drift_ppm - prev) >= self.min_ppm:
                changes.append((max(int(s.ref_start_ns) - ctx.m.t0_ns, 1), float(s.drift_ppm)))
            prev = s.drift_ppm
        if not changes:
            return []
        clk = ClockModel(offset_ns=cfg.clock.offset_ns, drift_ppm=float(segs[0].drift_ppm),
                                  steps=cfg.clock.steps, drift_changes=tuple(changes))
        new = with_phase(cfg.replace(clock=clk), ctx.basics.osc0_ns)
        desc = ", ".join(f"{d:.2f} ppm from {t / 1e9:.2f} s" for t, d in changes)
        return [Proposal(self.name, {"initial_ppm": float(segs[0].drift_ppm),
                                     "changes": [{"time_s": t / 1e9, "drift_ppm": d} for t, d in changes]},
                         new, f"clock fit: drift {segs[0].drift_ppm:.2f} ppm, then {desc}")]


class WireLossC(Candidate):
    """Packets lost on the wire (rounds or replies missing from the receiver's capture)."""

    name = "wire-loss"

    def present(self, cfg: ModelConfig) -> bool:
        return bool(cfg.loss_fwd or cfg.loss_rev)

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        c = ctx.m.obs.counts
        lf, lr = c["fwd_lost"], c["rev_lost"]
        if lf == 0 and lr == 0:
            return []
        pf = lf / max(ctx.m.n_rounds, 1)
        pr = lr / max(len(ctx.m.ctrl_seq), 1)
        new = cfg.replace(loss_fwd=min(pf, 0.99), loss_rev=min(pr, 0.99))
        return [Proposal(self.name, {"fwd": pf, "rev": pr, "fwd_se": binomial_se(lf, max(ctx.m.n_rounds, 1)),
                                     "rev_se": binomial_se(lr, max(len(ctx.m.ctrl_seq), 1))}, new,
                         f"{lf} plant packets and {lr} replies sent but never captured at the receiver")]


def _core(cfg: ModelConfig) -> tuple[int, int, str, str]:
    p = cfg.core_params()
    return p.plant_buffer, p.controller_buffer, p.plant_policy, p.controller_policy


#: rounds on each side of a spike over which a standing item's step in T_r is measured
STANDING_WINDOW = 50


def standing_steps(tr: np.ndarray, spikes: np.ndarray, empty: np.ndarray,
                   period_ns: int) -> list[tuple[int, float, float]]:
    """The spikes after which the measured T_r stays a sample time or more higher: a packet so
    late that a tick found nothing new (``empty``, per round, within two rounds of the spike),
    and the next tick two (one taken, one left standing in the buffer, which then delays every
    later one).  ``(round, step_ns, share of the later rounds that stay raised)`` per such
    spike; each window needs 3 known values."""
    out = []
    for r in spikes.tolist():
        if not np.asarray(empty[r:r + 3], dtype=bool).any():
            continue  # no tick went without it: a step here has another cause (a stall, a slip)
        before, after = tr[max(r - STANDING_WINDOW, 0):r], tr[r:r + STANDING_WINDOW]
        before, after = before[np.isfinite(before)], after[np.isfinite(after)]
        if before.size < 3 or after.size < 3:
            continue
        base = float(np.median(before))
        step = float(np.median(after)) - base
        if step >= period_ns / 2:
            later = tr[r:][np.isfinite(tr[r:])]
            out.append((int(r), step, float(np.mean(later - base >= period_ns / 2))))
    return out


class DeliveryTailC(Candidate):
    """Delivery-time spikes: packets delayed far beyond the body of the distribution
    (not counting those merely held up behind a spike on a FIFO wire); the spikes that left a
    packet standing in the next buffer (:func:`standing_steps`) are given by round."""

    name = "delivery-tail"

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        m = ctx.m
        c = m.cols
        effects = []
        measured = []  # the same spikes where they were measured (a spike that leaves a reply
        # standing in a buffer changes everything after it: the model then starts from it too)
        params: dict[str, Any] = {}
        ev = []
        arrivals = {"fwd": np.where(c["t_PD"] >= 0, c["t_PD"], -1), "rev": c["t_BD"]}
        for direction, name, body in (("fwd", "d_fwd", cfg.delivery_fwd), ("rev", "d_rev", cfg.delivery_rev)):
            d = m.obs.values[name]
            thr = tail_threshold(d)
            if thr is None:
                continue
            spike = np.isfinite(d) & (d > thr) & ~bunched(arrivals[direction])
            k = int(spike.sum())
            if k == 0:
                continue
            prob = k / int(np.isfinite(d).sum())
            extra = _spikes_extra(d[spike], body.mean_ns())
            effects.append(DeliveryTail(prob=prob, extra=extra, direction=direction))
            where = np.flatnonzero(spike)
            # which spikes left an item standing in the next buffer (T_r a sample time longer after them)
            empty = c["plant_empty"] if direction == "rev" else c["controller_empty"]
            standing = standing_steps(np.asarray(m.obs.values["T_r"], dtype=np.float64), where, empty,
                                      m.plant_period_ns)
            if direction == "rev":  # per round: its first reply, by the controller's seq
                where = np.asarray(c["reply_seq"])[where]
            ok = where >= 0
            span = m.n_rounds if direction == "fwd" else int(m.ctrl_seq.max()) + 1 if m.ctrl_seq.size else 0
            measured.append(DeliveryTail(prob=prob, extra=extra, direction=direction, span=span, events=tuple(
                zip(where[ok].tolist(), np.asarray(extra.values)[ok].tolist(), strict=True))))
            params[direction] = {"prob": prob, "prob_se": binomial_se(k, int(np.isfinite(d).sum())),
                                 "extra_median_ns": float(np.median(d[spike]) - body.mean_ns()),
                                 "extra_median_se_ns": median_se(d[spike]),
                                 "extra_max_ns": float(d[spike].max() - body.mean_ns()), "spikes": k,
                                 "standing": [{"round": r, "late_ns": float(d[r] - body.mean_ns()), "T_r_step_ns": st,
                                               "raised_share": sh,
                                               "buffer": _core(cfg)[1 if direction == "fwd" else 0]}
                                              for r, st, sh in standing]}
            ev.append(f"{k} {direction} delays above {thr / 1e3:.0f} us (max {d[spike].max() / 1e3:.0f} us)")
        if not effects:
            return []
        out = [Proposal(self.name, params, cfg.replace(effects=(*cfg.effects, *effects)), "; ".join(ev))]
        if measured:  # first: on a tie the spikes where they were measured win
            # a spike that left a packet standing (a tick read nothing new, T_r a sample time longer
            # from then on) is something a model without spikes cannot produce: decisive
            left = any(q["standing"] for q in params.values())
            out.insert(0, Proposal(self.name, {**params, "as_measured": True},
                                   cfg.replace(effects=(*cfg.effects, *measured)),
                                   "; ".join(ev) + " (the model has these spikes where they were measured)",
                                   decisive=left))
        return out


class ExecOverrunC(Candidate):
    """Controller steps that take much longer than usual (scope pulse widths)."""

    name = "exec-overrun"

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        te = ctx.m.obs.samples["T_e"]
        thr = tail_threshold(te)
        if thr is None:
            return []
        hit = te > thr
        k = int(hit.sum())
        if k == 0:
            return []
        prob = k / te.size
        base = cfg.exec_controller.mean_ns()
        eff = ExecOverrun(prob=prob, extra=_spikes_extra(te[hit], base), host="controller")
        return [Proposal(self.name, {"prob": prob, "prob_se": binomial_se(k, te.size),
                                     "extra_median_ns": float(np.median(te[hit]) - base),
                                     "extra_median_se_ns": median_se(te[hit]), "overruns": k},
                         cfg.replace(effects=(*cfg.effects, eff)),
                         f"{k} of {te.size} controller steps longer than {thr / 1e3:.0f} us (max {te.max() / 1e3:.0f} us)")]


class StallC(Candidate):
    """The plant's or the controller's process stopped now and then: a tick more than half
    a period late, then the missed ticks back to back (catch-up) or dropped (skip)."""

    name = "stall"
    repeatable = True

    @staticmethod
    def _hosts(cfg: ModelConfig) -> set[str]:
        return {getattr(e, "host", "") for e in cfg.effects if e.name == "stall"}

    def present(self, cfg: ModelConfig) -> bool:
        h = self._hosts(cfg)
        return "both" in h or {"plant", "controller"} <= h

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        m = ctx.m
        span_s = m.n_rounds * m.plant_period_ns / 1e9
        found: list[tuple[Stall, dict[str, Any], str]] = []
        have = self._hosts(cfg)
        for host, st, period in (("plant", plant_stalls(m)[0], m.plant_period_ns),
                                 ("controller", controller_stalls(m), m.controller_period_ns)):
            if not st.events or host in have:
                continue
            policy = "catch-up" if st.policy == "either" else st.policy
            spacing = (Distribution.empirical(np.maximum(st.spacing_ns, 1)) if st.spacing_ns.size
                       else Distribution.constant(100_000))
            eff = Stall(host=host, policy=policy, spacing=spacing, events=tuple(st.events))
            summ = st.summary(period, span_s)
            params = {"host": host, "policy": policy, **summ, "stalls_se": float(np.sqrt(len(st.events))),
                      "length_median_se_ns": median_se([n for _, n in st.events])}
            lens = sorted((n for _, n in st.events), reverse=True)
            shown = ", ".join(f"{n / 1e6:.1f} ms" for n in lens[:4]) + (" ..." if len(lens) > 4 else "")
            how = {"catch-up": f"then ran {st.missed} missed ticks back to back "
                               f"({(summ['catch_up_spacing_median_ns'] or 0) / 1e3:.0f} us apart)",
                   "skip": f"then dropped {st.missed} missed ticks"}.get(
                       st.policy, "(no tick was missed, so catch-up and skip behave alike)")
            ev = (f"the {host} ran {len(st.events)} ticks more than half a sample time late "
                  f"(by {shown}), {how}")
            found.append((eff, params, ev))
        # no other component makes a tick late by more than half a period (tick jitter stays below)
        out = [Proposal(self.name, p, cfg.replace(effects=(*cfg.effects, e)), ev, decisive=True)
               for e, p, ev in found]
        if len(found) == 2:
            (e1, p1, ev1), (e2, p2, ev2) = found
            pol = p1["policy"] if p1["policy"] == p2["policy"] else "mixed"
            out.append(Proposal(self.name, {"host": "both", "policy": pol, "plant": p1, "controller": p2},
                                cfg.replace(effects=(*cfg.effects, e1, e2)), f"{ev1}; {ev2}", decisive=True))
        return out


class TickJitterC(Candidate):
    """Ticks late by a random amount: controller tick times off the oscillator's grid
    (needs the scope), plant sends far later than usual after the nominal tick grid."""

    name = "tick-jitter"

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        m = ctx.m
        found: list[tuple[TickJitter, dict[str, Any], str]] = []
        if m.has_scope:  # without T_e, controller jitter and execution time cannot be told apart
            _, res = tick_residuals(m)
            res = res[~controller_stalls(m).affected]  # stalled ticks are the stall's
            spread = float(np.percentile(res, 99) - np.percentile(res, 1))
            if spread >= 5_000:
                jit = Distribution.empirical(np.maximum(np.rint(res), 0).astype(np.int64))
                found.append((TickJitter(jitter=jit, host="controller"),
                              {"host": "controller", "median_ns": float(np.median(res)),
                               "p99_ns": float(np.percentile(res, 99)),
                               # measured from the grid's 1st percentile: its error adds to both
                               # (res has two values at least: its p1-p99 spread is >= 5 us)
                               "median_se_ns": float(np.hypot(median_se(res) or 0.0, quantile_se(res, 0.01) or 0.0)),
                               "p99_se_ns": float(np.hypot(quantile_se(res, 0.99) or 0.0,
                                                           quantile_se(res, 0.01) or 0.0))},
                              f"controller ticks scatter {spread / 1e3:.0f} us (p1-p99) around the oscillator's grid"))
        _, stalled, shift = plant_stalls(m)
        late = plant_lateness(m, grid_shift=shift)[~stalled]
        k = int((late > 0).sum())
        if k:
            found.append((TickJitter(jitter=Distribution.empirical(late), host="plant"),
                          {"host": "plant", "late_ticks": k, "max_ns": int(late.max()),
                           "late_ticks_se": float(np.sqrt(k * (1.0 - k / late.size)))},
                          f"{k} plant sends more than 5 sigma later than usual after the tick grid "
                          f"(up to {late.max() / 1e3:.0f} us)"))
        out = [Proposal(self.name, p, cfg.replace(effects=(*cfg.effects, e)), ev) for e, p, ev in found]
        if len(found) == 2:
            out.append(Proposal(self.name, {"controller": found[0][1], "plant": found[1][1]},
                                cfg.replace(effects=(*cfg.effects, found[0][0], found[1][0])),
                                f"{found[0][2]}; {found[1][2]}"))
        return out


class BufferDepthC(Candidate):
    """Effective receive-buffer capacities other than the declared ones (searched)."""

    name = "buffer-depth"
    searched = True
    CONTROLLER: ClassVar[tuple[int, ...]] = (1, 2, 3, 4, 6, 8)
    PLANT: ClassVar[tuple[int, ...]] = (1, 2, 3, 4, 8, 16, 64)

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        pb, cb, _, _ = _core(cfg)
        o = ctx.m.obs
        ev = (f"measured: {o.count_text('ctrl_dropped')} controller / {o.count_text('plant_dropped')} plant buffer "
              f"drops, {o.count_text('ctrl_empty')} / {o.count_text('plant_empty')} empty reads")
        others = tuple(e for e in cfg.effects if e.name != self.name)
        out = []
        for cap in self.CONTROLLER:
            if cap != cb:
                new = cfg.replace(effects=(*others, BufferDepth(plant=pb if pb != ctx.basics.plant_buffer else None, controller=cap)))
                out.append(Proposal(self.name, {"controller": cap, "plant": pb, "declared_controller": ctx.basics.controller_buffer},
                                    new, ev))
        # without the plant's 'consumed' field nothing in the captures depends on its buffer
        for cap in sorted(set(self.PLANT) | {ctx.basics.plant_buffer}) if o.plant_side else ():
            if cap != pb:
                new = cfg.replace(effects=(*others, BufferDepth(plant=cap, controller=cb if cb != ctx.basics.controller_buffer else None)))
                out.append(Proposal(self.name, {"plant": cap, "controller": cb, "declared_plant": ctx.basics.plant_buffer}, new, ev))
        return out


class ReadPolicyC(Candidate):
    """The reader takes the newest packet and discards the rest instead of FIFO."""

    name = "read-policy"
    searched = True

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        pb, cb, pp, cp = _core(cfg)
        o = ctx.m.obs
        out = []
        for host, cap, pol in (("controller", cb, cp), ("plant", pb, pp)):
            if host == "plant" and not o.plant_side:
                continue  # nothing in the captures depends on the plant's read policy
            if cap >= 2 and pol == "fifo":  # with one slot both policies behave alike
                new = cfg.replace(effects=(*cfg.effects, ReadPolicy(policy="newest", host=host)))
                out.append(Proposal(self.name, {"host": host, "policy": "newest"}, new,
                                    f"measured {o.count_text('ctrl_dropped')} controller / {o.count_text('plant_dropped')} plant drops with "
                                    f"a {cap}-packet {host} buffer"))
        return out


class ReorderingC(Candidate):
    """Packets overtaking each other on the wire (arrivals out of sequence order)."""

    name = "reordering"

    def propose(self, ctx: Context, cfg: ModelConfig) -> list[Proposal]:
        c = ctx.m.obs.counts
        f, r = c["fwd_reordered"], c["rev_reordered"]
        if f == 0 and r == 0:
            return []
        direction = "both" if (f and r) else ("fwd" if f else "rev")
        return [Proposal(self.name, {"direction": direction, "fwd_reordered": f, "rev_reordered": r},
                         cfg.replace(effects=(*cfg.effects, Reordering(direction=direction))),
                         f"{f} plant packets and {r} replies arrived before an earlier one")]


CATALOG: tuple[Candidate, ...] = (
    ClockDriftC(), ClockStepC(), DriftChangeC(), WireLossC(), DeliveryTailC(), ExecOverrunC(), TickJitterC(),
    BufferDepthC(), ReadPolicyC(), ReorderingC(), StallC(),
)
