"""What a payload layout lets the captures determine.

Four layouts: the round alone (the plant's tick counter, echoed by the controller),
plus the controller's ``seq`` in its replies, plus the plant's ``consumed`` (which reply
it applied at each tick), or both.  A quantity a layout cannot determine is unknown
(``null``), with the reason from :meth:`Layout.unknown`; the README's layout table says
the same.

Examples
--------
>>> Layout(has_seq=False, consumed=None).name
'round'
>>> sorted(Layout(has_seq=True, consumed=None).unknown())[:2]
['D_q2', 'T_r']
>>> Layout(has_seq=True, consumed="seq").unknown()
{}
"""

from __future__ import annotations

from dataclasses import dataclass

from ..rig import RigProfile

NO_CONSUMED = ("the plant's packets carry no 'consumed' field (which reply it applied at each tick), "
               "so the plant tick that applies a reply is not in the captures")
ROUND_CONSUMED = ("'consumed' holds the round of the applied reply and replies carry no 'seq': a tick that "
                  "applied a stale reply (the same round again) looks like an empty read, and which of a "
                  "round's replies was dropped is not known")


@dataclass(frozen=True)
class Layout:
    """A rig's payload layout, as far as timing is concerned.

    Attributes
    ----------
    has_seq : bool
        Replies carry the controller's tick counter ``seq``.
    consumed : {"seq", "round"} or None
        What the plant's ``consumed`` field holds: the applied reply's ``seq``, or (replies
        without ``seq``) the round it carried; None: no such field.
    """

    has_seq: bool
    consumed: str | None

    @property
    def name(self) -> str:
        parts = ["round"] + (["seq"] if self.has_seq else []) + (["consumed"] if self.consumed else [])
        return "+".join(parts)

    @property
    def plant_side(self) -> bool:
        """The plant tick that applies each round is known (T_r, D_q2)."""
        return self.consumed is not None

    def unknown(self) -> dict[str, str]:
        """Quantities this layout cannot determine -> why (empty: everything is measurable)."""
        out: dict[str, str] = {}
        if self.consumed is None:
            for q in ("T_r", "D_q2", "plant_buffer_drops", "plant_empty_reads"):
                out[q] = NO_CONSUMED
        elif self.consumed == "round":
            for q in ("plant_buffer_drops", "plant_empty_reads"):
                out[q] = ROUND_CONSUMED
        return out

    def notes(self, matched: bool = True) -> list[str]:
        """The analyzer's notes for this layout: the reason for every unknown, and (with
        ``matched``: both captures have replies) how seq-less replies are matched."""
        out: list[str] = []
        unk = self.unknown()
        by_reason: dict[str, list[str]] = {}
        for q, why in unk.items():
            by_reason.setdefault(why, []).append(q)
        for why, qs in by_reason.items():
            out.append(f"payload layout '{self.name}': {', '.join(qs)} unknown: {why}")
        if not self.has_seq and matched:
            out.append(f"payload layout '{self.name}': replies carry no 'seq': each arrival is matched to a send "
                       "carrying the same round, in order (per round, the last arrival to the last send before it)")
        return out

    def to_dict(self) -> dict[str, object]:
        return {"name": self.name, "seq": self.has_seq, "consumed": self.consumed, "unknown": self.unknown()}


def layout_of(profile: RigProfile) -> Layout:
    """The :class:`Layout` of a rig profile."""
    if profile.messages is not None:
        return Layout(has_seq=profile.messages.controller_to_plant.seq is not None, consumed=None)
    has_seq = profile.controller_to_plant.get("seq") is not None
    consumed = None if profile.plant_to_controller.get("consumed") is None else ("seq" if has_seq else "round")
    return Layout(has_seq=has_seq, consumed=consumed)


__all__ = ["Layout", "layout_of"]
