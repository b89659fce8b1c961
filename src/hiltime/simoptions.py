"""What a simulation is asked for, in the words of ``hiltime simulate``'s options (light: no model import).

:class:`ModelOptions` holds the model options (clock, network, hosts) as given, with the
defaults for the others and the set of names given (a model file given beside them is
changed only by those); :func:`parse_start_ns` reads ``--start``.  Both the command and
:func:`hiltime.simulate` build their model from these (:mod:`hiltime.simulation`).

Examples
--------
>>> o = ModelOptions.of(drift_ppm=-40, delivery="200us")
>>> o.drift_ppm, o.delivery, sorted(o.given)
(-40.0, '200us', ['delivery', 'drift_ppm'])
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from datetime import UTC, datetime
from decimal import Decimal, InvalidOperation

from .errors import ParameterError
from .units import NS_PER_S

# per direction; both together give the thesis's delivery time T_d of about 0.2 ms (§4.2.2)
DEFAULT_DELIVERY = "gamma:min=75us,mean=100us,shape=2"
DEFAULT_SPIKES = "0.002:uniform:low=300us,high=2.8ms"
DEFAULT_EXEC = "normal:mean=27us,std=1us"
DEFAULT_PLANT_EXEC = "normal:mean=50us,std=5us"
DEFAULT_START = "2025-06-02T10:00:00Z"
DEFAULT_PHASE = 0.0025
#: Most rounds one simulation may ask for: about 2.5 KB of memory each (10^7: ~14 h at 5 ms, ~25 GB).
MAX_ROUNDS = 10_000_000
#: Largest receive-buffer capacity (packets) an option may give.
MAX_BUFFER = 1_000_000
#: The first second a pcap/pcapng timestamp of 32-bit seconds cannot hold (year 2106).
START_MAX_S = 2**32

#: An option's value as given: a duration or distribution as text (or a number of seconds),
#: a number, or (``clock_step``, ``drift_change``) a list of ``T:VALUE`` texts.
OptionValue = str | float | int | Sequence[str] | None

_NUMBERS = ("drift_ppm", "loss", "loss_fwd", "loss_rev")
_COUNTS = ("controller_buffer", "plant_buffer")
_LISTS = ("clock_step", "drift_change")


@dataclass(frozen=True)
class ModelOptions:
    """The model options of ``hiltime simulate`` (names as its long options, ``_`` for ``-``).

    Durations and distributions stay text here (parsed, with the option named in any error,
    when the model is built); ``given`` names the options given (the others hold defaults).
    """

    drift_ppm: float = 0.0
    offset: str = "0"
    clock_step: tuple[str, ...] = ()
    drift_change: tuple[str, ...] = ()
    phase: str = str(DEFAULT_PHASE)
    delivery: str = DEFAULT_DELIVERY
    delivery_fwd: str | None = None
    delivery_rev: str | None = None
    spikes: str = DEFAULT_SPIKES
    loss: float = 0.0
    loss_fwd: float | None = None
    loss_rev: float | None = None
    sample_time: str | None = None
    exec: str = DEFAULT_EXEC
    plant_exec: str = DEFAULT_PLANT_EXEC
    controller_buffer: int | None = None
    plant_buffer: int | None = None
    given: frozenset[str] = field(default=frozenset())

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Every model option's name."""
        return tuple(f.name for f in fields(cls) if f.name != "given")

    @classmethod
    def of(cls, **given: OptionValue) -> ModelOptions:
        """The options from keyword values; an unknown name or a value of the wrong kind is refused."""
        known = cls.names()
        values: dict[str, object] = {}
        for name, v in given.items():
            opt = "--" + name.replace("_", "-")
            if name not in known:
                raise ParameterError(f"{name}: not a simulation option (known: {', '.join(known)})")
            if v is None:
                continue
            if name in _LISTS:
                items = [v] if isinstance(v, str) else v
                if not isinstance(items, Sequence) or not all(isinstance(x, str) for x in items):
                    raise ParameterError(f"{opt}: expected a list of 'T:VALUE' texts, got {v!r}")
                values[name] = tuple(items)
            elif name in _COUNTS:
                if isinstance(v, bool) or not isinstance(v, int):
                    raise ParameterError(f"{opt}: expected a whole number of packets, got {v!r}")
                values[name] = v
            elif name in _NUMBERS:
                try:
                    x = float(v)  # type: ignore[arg-type]
                except (TypeError, ValueError):
                    raise ParameterError(f"{opt}: not a number: {v!r}") from None
                if isinstance(v, bool) or not math.isfinite(x):
                    raise ParameterError(f"{opt}: not a finite number: {v!r}")
                values[name] = x
            elif isinstance(v, str | int | float) and not isinstance(v, bool):
                values[name] = str(v)
            else:
                raise ParameterError(f"{opt}: expected a duration or a distribution as text, got {v!r}")
        return cls(**values, given=frozenset(values))  # type: ignore[arg-type]


def parse_start_ns(text: str) -> int:
    """``--start``: ISO 8601 (fraction up to 9 digits) or epoch seconds -> epoch ns, exactly.

    Examples
    --------
    >>> parse_start_ns("2025-06-02T10:00:00Z"), parse_start_ns("1.5")
    (1748858400000000000, 1500000000)
    >>> parse_start_ns("1970-01-01T00:00:01.000000001+00:00")
    1000000001
    """
    t = text.strip()
    try:
        sec = Decimal(t)
    except InvalidOperation:
        pass
    else:
        if not sec.is_finite() or not 0 <= sec < START_MAX_S:
            raise ParameterError(f"--start: must be a time within 1970..2106 (a pcap's 32-bit seconds), got {text!r}")
        return int(sec * NS_PER_S)
    m = re.fullmatch(r"([^.]*?)(?:\.(\d{1,9}))?(Z|[+-]\d\d:?\d\d)?", t)
    if not m:
        raise ParameterError(f"--start: not an ISO time or epoch seconds: {text!r}")
    base, frac, tz = m.group(1), m.group(2) or "", m.group(3) or "+00:00"
    try:
        dt = datetime.fromisoformat(base + ("+00:00" if tz == "Z" else tz))
    except ValueError:
        raise ParameterError(f"--start: not an ISO time or epoch seconds: {text!r}") from None
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    whole = int((dt - datetime(1970, 1, 1, tzinfo=UTC)).total_seconds())
    ns = whole * NS_PER_S + int(frac.ljust(9, "0")) if frac else whole * NS_PER_S
    if not 0 <= ns < START_MAX_S * NS_PER_S:
        raise ParameterError(f"--start: must be a time within 1970..2106 (a pcap's 32-bit seconds), got {text!r}")
    return ns
